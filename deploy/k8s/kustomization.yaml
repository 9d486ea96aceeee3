# GuardAD on Kubernetes: `kubectl apply -k deploy/k8s` (after creating the API-key Secret, see
# secret-api-keys.example.yaml). Set your image with `kustomize edit set image guardad=<registry>/guardad:<tag>`.
# Redis is a choice, one of the two components below (each generates the guardad-redis ConfigMap that the
# gateway and logic read Redis's topology from):
#   redis-sentinel  in the cluster: a StatefulSet of 3 pods, Redis (a master, 2 replicas) + Sentinel each
#   redis-external  a managed/external Redis Cluster or Sentinel: its endpoints in redis-external/redis.env,
#                   its credentials in a Secret you create (redis-external/secret-redis.example.yaml)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: guardad
labels:
  - pairs:
      app.kubernetes.io/part-of: guardad
    includeSelectors: false
resources:
  - namespace.yaml
  - perception.yaml
  - logic.yaml
  - revision.yaml
  - gateway.yaml
  - networkpolicy.yaml
components:
  - redis-sentinel  # or redis-external
# The rule file the logic service loads (GUARDAD_LOGIC_RULES_PATH). rules/default.mln is a copy of the shipped
# services/logic/rulesets/default.mln (kustomize loads only files under this directory; a test keeps the two
# equal). Edit it, or point an overlay at your own file; the name's hash suffix rolls the logic pods on change.
configMapGenerator:
  - name: guardad-rules
    files:
      - default.mln=rules/default.mln
images:
  - name: guardad
    newTag: 0.1.0
