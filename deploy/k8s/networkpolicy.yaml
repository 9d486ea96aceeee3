# Who may connect to what (ingress; the kubelet's probes are not subject to these policies). The gateway is the
# public entry and stays open; logic, perception and revision answer only gateway pods (and a Prometheus, on
# the metrics port); Redis answers only logic and gateway pods (the gateway keeps the inspector's history
# there). Needs a CNI that enforces NetworkPolicy (Calico, Cilium, ...). With service-to-service auth
# (GUARDAD_SERVICE_TOKEN_FILE, mutual TLS) a pod that gets through still cannot call an internal service.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: internal-from-gateway
spec:
  podSelector:
    matchExpressions:
      - key: app.kubernetes.io/name
        operator: In
        values: [logic, perception, revision]
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: gateway
      ports:
        - port: grpc
        - port: http
    - from:
        - namespaceSelector: {}
          podSelector:
            matchLabels:
              app.kubernetes.io/name: prometheus
      ports:
        - port: http
---
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: redis-from-logic-and-gateway
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/name: redis
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: logic
        - podSelector:
            matchLabels:
              app.kubernetes.io/name: gateway
      ports:
        - port: redis
