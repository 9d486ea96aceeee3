#!/bin/sh
# Write this pod's Sentinel configuration (Sentinel rewrites it, so it lives in a writable emptyDir) for the
# master the other sentinels name, then run it. Sentinels find the replicas and each other from the master.
set -eu
. /etc/redis/find-master.sh
cat > /sentinel/sentinel.conf <<CONF
port 26379
sentinel resolve-hostnames yes
sentinel announce-hostnames yes
sentinel announce-ip $me
sentinel monitor $SERVICE $master 6379 2
sentinel down-after-milliseconds $SERVICE 5000
sentinel failover-timeout $SERVICE 60000
sentinel parallel-syncs $SERVICE 1
CONF
exec redis-server /sentinel/sentinel.conf --sentinel
