#!/bin/sh
# Redis's readiness: it answers, and a replica is in sync with its master. The StatefulSet starts and updates
# pods one at a time, waiting for each to be ready, so a rolling update never stops the master (whose
# replica then takes over) before its replicas have caught up.
info="$(redis-cli info replication)" || exit 1
case "$info" in
  *role:master*|*master_link_status:up*) exit 0 ;;
esac
exit 1
