# Sourced by start-redis.sh and start-sentinel.sh: sets $me (this pod's name under the headless Service) and
# $master (the master the other pods' sentinels name; the StatefulSet's pod 0 when none answers).
me="$HOSTNAME.$HEADLESS_SERVICE"
master=""
i=0
while [ "$i" -lt "$REPLICAS" ]; do
  peer="$STATEFULSET-$i.$HEADLESS_SERVICE"
  i=$((i + 1))
  [ "$peer" = "$me" ] && continue
  reply="$(timeout 2 redis-cli -h "$peer" -p 26379 sentinel get-master-addr-by-name "$SERVICE" 2>/dev/null | head -n 1)" || reply=""
  if [ -n "$reply" ] && [ "$reply" != "(nil)" ]; then
    master="$reply"
    break
  fi
done
[ -n "$master" ] || master="$STATEFULSET-0.$HEADLESS_SERVICE"
