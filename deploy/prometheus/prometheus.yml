# Prometheus for the docker-compose topology: scrapes every gateway and logic replica's /metrics (REST port
# 8080). In Kubernetes, those pods carry prometheus.io/scrape annotations instead (deploy/k8s/*.yaml).
global:
  scrape_interval: 5s
  evaluation_interval: 15s

# Alerts (dependency down, degraded answers); docker-compose mounts deploy/prometheus/alerts.yml here.
rule_files:
  - /etc/prometheus/alerts.yml

scrape_configs:
  - job_name: guardad-gateway
    metrics_path: /metrics
    scheme: http
    # DNS service discovery: every gateway container on the compose network (several if it is scaled).
    dns_sd_configs:
      - names: ["gateway"]
        type: A
        port: 8080
        refresh_interval: 15s
  - job_name: guardad-logic
    metrics_path: /metrics
    scheme: http
    # The logic-state service's own counters (decisions, degraded answers, races, window cache).
    dns_sd_configs:
      - names: ["logic"]
        type: A
        port: 8080
        refresh_interval: 15s
