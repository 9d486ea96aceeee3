# Redis in the cluster: a StatefulSet of 3 pods, each a Redis (one master, two replicas) and
# a Sentinel (quorum 2) that promotes a replica when the master is down for 5 s; the gateway and logic find
# the master through the sentinels (GUARDAD_LOGIC_REDIS_MODE=sentinel, redis.env). Needs 3 nodes (the pods
# refuse to share one: a node that held two sentinels would take the quorum with it) and a default
# StorageClass (each pod keeps its append-only file on a 1 GiB claim).
# The default choice of deploy/k8s/kustomization.yaml (its `components:`).
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
resources:
  - redis.yaml
configMapGenerator:
  # Where the gateway and logic find Redis (their envFrom); the name's hash suffix rolls them on change.
  - name: guardad-redis
    envs:
      - redis.env
  # The Redis and Sentinel configuration and start scripts the StatefulSet's pods run.
  - name: redis-config
    files:
      - redis.conf
      - find-master.sh
      - ready.sh
      - start-redis.sh
      - start-sentinel.sh
