#!/bin/bash
# Run this directory's StatefulSet on one Linux host, as far as its start scripts see it: 3 "pods" are network
# namespaces on a bridge, each with the pod names in /etc/hosts (as the headless Service gives them), the
# redis-config files at /etc/redis and its own /data and /sentinel. It starts them in order (each ready before
# the next, as OrderedReady does), writes a window with GuardAD's Sentinel client, kills the master's pod,
# waits for the failover, restarts the pod (its data kept, as on its claim) and checks it rejoined as a
# replica and the window is intact. Needs root (ip netns), iproute2, redis-server and redis-cli.
#
#   sudo deploy/k8s/redis-sentinel/simulate.sh      # from the repository root; PYTHON=... for another venv
set -euo pipefail
SRC="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$SRC/../../.." && pwd)"
PYTHON="${PYTHON:-$ROOT/.venv/bin/python}"
D="$(mktemp -d /tmp/guardad-sentinel-sim.XXXXXX)"
NET=10.231.0
created=()
for dir in /data /sentinel; do [ -e "$dir" ] || { mkdir "$dir"; created+=("$dir"); }; done

cleanup() {
  for i in 0 1 2; do
    [ -f "$D/pod$i.pid" ] && kill -9 -- "-$(cat "$D/pod$i.pid")" 2>/dev/null || true
    ip netns pids "gsc$i" 2>/dev/null | xargs -r kill -9 || true
    ip netns del "gsc$i" 2>/dev/null || true
    rm -rf "/etc/netns/gsc$i"
  done
  rmdir /etc/netns 2>/dev/null || true
  ip link del gscbr 2>/dev/null || true
  for dir in "${created[@]}"; do rmdir "$dir"; done
  rm -rf "$D"
}
trap cleanup EXIT

ip link add gscbr type bridge && ip addr add "$NET.1/24" dev gscbr && ip link set gscbr up
for i in 0 1 2; do
  ip netns add "gsc$i"
  ip link add "gscv$i" type veth peer name eth0 netns "gsc$i"
  ip link set "gscv$i" master gscbr up
  ip -n "gsc$i" addr add "$NET.1$i/24" dev eth0
  ip -n "gsc$i" link set eth0 up && ip -n "gsc$i" link set lo up
  mkdir -p "/etc/netns/gsc$i/redis" "$D/data$i" "$D/sentinel$i"
  printf '127.0.0.1 localhost\n%s.10 redis-0.redis\n%s.11 redis-1.redis\n%s.12 redis-2.redis\n' "$NET" "$NET" "$NET" \
    > "/etc/netns/gsc$i/hosts"
  cp "$SRC"/*.sh "$SRC/redis.conf" "/etc/netns/gsc$i/redis/"
done

in_pod() { ip netns exec "gsc$1" "${@:2}"; }
pod() {  # start pod $1 (the StatefulSet's env), wait until both containers are ready
  local i=$1
  setsid ip netns exec "gsc$i" env HOSTNAME="redis-$i" STATEFULSET=redis HEADLESS_SERVICE=redis REPLICAS=3 SERVICE=guardad \
    sh -c "mount --bind $D/data$i /data && mount --bind $D/sentinel$i /sentinel &&
      { sh /etc/redis/start-redis.sh >>$D/redis$i.log 2>&1 & sh /etc/redis/start-sentinel.sh >>$D/sentinel$i.log 2>&1 & wait; }" &
  echo $! > "$D/pod$i.pid"
  disown  # killed on purpose below: no job report
  for _ in $(seq 150); do
    in_pod "$i" sh /etc/redis/ready.sh 2>/dev/null && in_pod "$i" redis-cli -p 26379 ping 2>/dev/null | grep -q PONG && return 0
    sleep 0.2
  done
  echo "pod $i did not become ready (logs: $D)"; exit 1
}
role() { in_pod "$1" redis-cli info replication | tr -d '\r' | grep -E '^(role|master_host|master_link_status):' | tr '\n' ' '; }
master() { in_pod "$1" redis-cli -p 26379 sentinel get-master-addr-by-name guardad | head -n 1; }
window() {  # append seq $2 to a session's window through the sentinels, from pod $1's network; print the window
  in_pod "$1" env PYTHONPATH="$ROOT" "$PYTHON" - "$2" <<'PY'
import asyncio, sys
from services.logic.store import RedisWindowStore, SessionKey, StoredStep
from services.logic.store.topology import RedisTopology
async def main(seq: int) -> None:
    sentinels = ("redis-0.redis:26379", "redis-1.redis:26379", "redis-2.redis:26379")
    store = RedisWindowStore.from_topology(RedisTopology(mode="sentinel", sentinels=sentinels, sentinel_service="guardad"), timeout_s=2.0)
    key = SessionKey("sim", "car-1")
    await store.append(key, StoredStep(seq, f"d{seq}", b"r", b"{}"), expected_last_seq=seq - 1 or None, max_len=8, ttl_s=600.0)
    print(" ".join(str(e.seq) for e in await store.read(key)))
    await store.close()
asyncio.run(main(int(sys.argv[1])))
PY
}
check() { if [ "$2" = "$3" ]; then echo "ok: $1"; else echo "FAILED: $1: '$2', expected '$3' (logs: $D)"; trap - EXIT; exit 1; fi; }

pod 0; pod 1; pod 2
sleep 12  # the sentinels learn the replicas from the master's INFO, every 10 s
for i in 0 1 2; do check "sentinel $i names the master" "$(master "$i")" redis-0.redis; done
check "window through the sentinels" "$(window 1 1)" "1"
kill -9 -- "-$(cat "$D/pod0.pid")"
for _ in $(seq 60); do [ "$(master 1)" != redis-0.redis ] && break; sleep 0.5; done
promoted="$(master 1)"
check "a replica promoted" "$([ "$promoted" != redis-0.redis ] && master 2)" "$promoted"
pod 0
check "the old master rejoined as a replica" "$(role 0)" "role:slave master_host:$promoted master_link_status:up "
check "window intact after the failover" "$(window 2 2)" "1 2"
