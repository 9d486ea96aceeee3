# The GuardAD topology: Redis, perception, logic, revision and the gateway, each its own container from one
# image, plus Prometheus and Grafana. See README "Deployment".
#
#   GUARDAD_GATEWAY_API_KEYS='dev-key=dev' docker compose up --build
#
# Public ports: gateway REST 8080 and gRPC 50051, Prometheus 9090, Grafana 3000. The other services are only
# reachable inside the compose network. Every GuardAD container listens on 8080 (REST) and 50051 (gRPC).
#
# Optional profile `cluster` (docker compose --profile cluster up --build): a Redis Cluster of 6 nodes (3 masters,
# 3 replicas) formed by a one-shot container, and a second logic + gateway pair in cluster mode on it (gateway
# REST 8081, gRPC 50052), beside the standalone stack; perception and revision are shared.

x-guardad: &guardad
  image: guardad:0.1.0
  build:
    context: .
    dockerfile: Dockerfile
  restart: unless-stopped
  init: true
  read_only: true
  tmpfs:
    - /tmp
  security_opt:
    - no-new-privileges:true

# The cluster's seed nodes (the guard discovers the others from them).
x-redis-cluster-nodes: &redis-cluster-nodes redis-node-1:6379,redis-node-2:6379,redis-node-3:6379

x-redis-cluster-node: &redis-cluster-node
  image: redis:7
  profiles: ["cluster"]
  # As the standalone Redis: session state only, no persistence (nodes.conf is the cluster's own state).
  command:
    - redis-server
    - --cluster-enabled
    - "yes"
    - --cluster-config-file
    - nodes.conf
    - --cluster-node-timeout
    - "5000"
    - --save
    - ""
    - --appendonly
    - "no"
    - --maxmemory
    - 512mb
    - --maxmemory-policy
    - volatile-lru
  restart: unless-stopped
  healthcheck:
    test: ["CMD", "redis-cli", "ping"]
    interval: 5s
    timeout: 3s
    retries: 10

x-ready: &ready
  interval: 5s
  timeout: 3s
  retries: 6
  start_period: 20s

services:
  redis:
    image: redis:7
    # Session windows only (TTL'd, rebuilt by the next steps): no snapshots, no AOF.
    command:
      - redis-server
      - --save
      - ""
      - --appendonly
      - "no"
      - --maxmemory
      - 512mb
      - --maxmemory-policy
      - volatile-lru
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 10

  perception:
    <<: *guardad
    command: ["serve", "perception"]
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      GUARDAD_PERCEPTION_THREADS: "1"
      GUARDAD_PERCEPTION_WORKERS: "2"
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"

  logic:
    <<: *guardad
    command: ["serve", "logic"]
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      GUARDAD_LOGIC_STORE: redis
      GUARDAD_LOGIC_REDIS_URL: redis://redis:6379/0
      # To use your own rules: mount a file and point at it, e.g.
      #   volumes: ["./my-rules.mln:/etc/guardad/rules/rules.mln:ro"]
      #   GUARDAD_LOGIC_RULES_PATH: /etc/guardad/rules/rules.mln
    depends_on:
      redis:
        condition: service_healthy
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"

  revision:
    <<: *guardad
    command: ["serve", "revision"]
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      # The driving model to re-query (OpenAI-compatible); empty: the caller re-queries its own model.
      GUARDAD_REVISION_MODEL_URL: ${GUARDAD_REVISION_MODEL_URL:-}
      GUARDAD_REVISION_MODEL_NAME: ${GUARDAD_REVISION_MODEL_NAME:-default}
      GUARDAD_REVISION_STRATEGY: ${GUARDAD_REVISION_STRATEGY:-reprompt}
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"

  gateway:
    <<: *guardad
    command: ["serve", "gateway"]
    ports:
      - "8080:8080"
      - "50051:50051"
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      GUARDAD_GATEWAY_LOGIC_TARGET: logic:50051
      GUARDAD_GATEWAY_PERCEPTION_TARGET: perception:50051
      GUARDAD_GATEWAY_REVISION_TARGET: revision:50051
      GUARDAD_GATEWAY_REMOTE_TIMEOUT_S: "1.0"
      # The decision inspector's history, shared by every gateway replica.
      GUARDAD_GATEWAY_HISTORY_STORE: redis
      GUARDAD_GATEWAY_HISTORY_REDIS_URL: redis://redis:6379/0
      # Auth is on: without keys every request is refused. Set keys ('key1=tenant1,key2=tenant2') in the
      # shell or in .env; GUARDAD_GATEWAY_AUTH_DISABLED=true only for local experiments.
      GUARDAD_GATEWAY_API_KEYS: ${GUARDAD_GATEWAY_API_KEYS:-}
      GUARDAD_GATEWAY_AUTH_DISABLED: ${GUARDAD_GATEWAY_AUTH_DISABLED:-false}
      GUARDAD_GATEWAY_RATE_LIMIT_RPS: ${GUARDAD_GATEWAY_RATE_LIMIT_RPS:-0}
    depends_on:
      perception:
        condition: service_healthy
      logic:
        condition: service_healthy
      revision:
        condition: service_healthy
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"

  prometheus:
    image: prom/prometheus:v2.53.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=2d
      - --web.enable-lifecycle
    ports:
      - "9090:9090"
    volumes:
      - ./deploy/prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./deploy/prometheus/alerts.yml:/etc/prometheus/alerts.yml:ro
    restart: unless-stopped
    depends_on:
      gateway:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:9090/-/ready"]
      interval: 10s
      timeout: 3s
      retries: 6

  grafana:
    image: grafana/grafana:11.1.0
    ports:
      - "3000:3000"
    environment:
      GF_SECURITY_ADMIN_USER: ${GRAFANA_ADMIN_USER:-admin}
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:-admin}
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/guardad.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
    restart: unless-stopped
    depends_on:
      prometheus:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "wget", "-q", "-O", "/dev/null", "http://127.0.0.1:3000/api/health"]
      interval: 10s
      timeout: 3s
      retries: 6

  # --- profile cluster -------------------------------------------------------------------------------------
  redis-node-1: *redis-cluster-node
  redis-node-2: *redis-cluster-node
  redis-node-3: *redis-cluster-node
  redis-node-4: *redis-cluster-node
  redis-node-5: *redis-cluster-node
  redis-node-6: *redis-cluster-node

  redis-cluster-init:
    image: redis:7
    profiles: ["cluster"]
    # Forms the cluster once (3 masters, a replica each), then exits; a cluster already formed is left as it
    # is. `--cluster create` wants addresses, not names.
    entrypoint: ["sh", "-c"]
    command:
      - |
        set -e
        ok() { redis-cli -h redis-node-1 cluster info | grep -q '^cluster_state:ok'; }
        if ok; then exit 0; fi
        nodes=""
        for n in 1 2 3 4 5 6; do nodes="$$nodes $$(getent hosts redis-node-$$n | cut -d' ' -f1):6379"; done
        redis-cli --cluster create $$nodes --cluster-replicas 1 --cluster-yes
        until ok; do sleep 1; done
    restart: "no"
    depends_on:
      redis-node-1:
        condition: service_healthy
      redis-node-2:
        condition: service_healthy
      redis-node-3:
        condition: service_healthy
      redis-node-4:
        condition: service_healthy
      redis-node-5:
        condition: service_healthy
      redis-node-6:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "redis-cli -h redis-node-1 cluster info | grep -q '^cluster_state:ok'"]
      interval: 5s
      timeout: 3s
      retries: 10

  logic-cluster:
    <<: *guardad
    profiles: ["cluster"]
    command: ["serve", "logic"]
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      GUARDAD_LOGIC_STORE: redis
      GUARDAD_LOGIC_REDIS_MODE: cluster
      GUARDAD_LOGIC_REDIS_CLUSTER_NODES: *redis-cluster-nodes
    depends_on:
      redis-cluster-init:
        condition: service_completed_successfully
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"

  gateway-cluster:
    <<: *guardad
    profiles: ["cluster"]
    command: ["serve", "gateway"]
    ports:
      - "8081:8080"
      - "50052:50051"
    environment:
      GUARDAD_HOST: 0.0.0.0
      GUARDAD_PORT: "8080"
      GUARDAD_GRPC_PORT: "50051"
      GUARDAD_GATEWAY_LOGIC_TARGET: logic-cluster:50051
      GUARDAD_GATEWAY_PERCEPTION_TARGET: perception:50051
      GUARDAD_GATEWAY_REVISION_TARGET: revision:50051
      GUARDAD_GATEWAY_REMOTE_TIMEOUT_S: "1.0"
      # The inspector's history on the same cluster (no history URL: the logic's Redis settings).
      GUARDAD_GATEWAY_HISTORY_STORE: redis
      GUARDAD_LOGIC_REDIS_MODE: cluster
      GUARDAD_LOGIC_REDIS_CLUSTER_NODES: *redis-cluster-nodes
      GUARDAD_GATEWAY_API_KEYS: ${GUARDAD_GATEWAY_API_KEYS:-}
      GUARDAD_GATEWAY_AUTH_DISABLED: ${GUARDAD_GATEWAY_AUTH_DISABLED:-false}
      GUARDAD_GATEWAY_RATE_LIMIT_RPS: ${GUARDAD_GATEWAY_RATE_LIMIT_RPS:-0}
    depends_on:
      perception:
        condition: service_healthy
      logic-cluster:
        condition: service_healthy
      revision:
        condition: service_healthy
    healthcheck:
      <<: *ready
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/health/ready', timeout=2)"
