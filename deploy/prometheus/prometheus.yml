# Prometheus for the docker-compose topology: scrapes every gateway replica's /metrics (REST port 8080).
# In Kubernetes, the gateway pods carry prometheus.io/scrape annotations instead (deploy/k8s/gateway.yaml).
global:
  scrape_interval: 5s
  evaluation_interval: 15s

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
