#!/bin/sh
# Start this pod's Redis as the master the sentinels name, or as its replica. Before any sentinel answers
# (the StatefulSet's first start: pods start in order) redis-0 is the master.
set -eu
. /etc/redis/find-master.sh
if [ "$master" = "$me" ]; then
  exec redis-server /etc/redis/redis.conf --replica-announce-ip "$me"
fi
exec redis-server /etc/redis/redis.conf --replica-announce-ip "$me" --replicaof "$master" 6379
