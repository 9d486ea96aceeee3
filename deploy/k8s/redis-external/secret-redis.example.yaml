# Credentials for the external Redis (redis-external): GUARDAD_LOGIC_REDIS_URL and, for Sentinel set-ups whose
# sentinels have a password of their own, GUARDAD_LOGIC_REDIS_SENTINEL_PASSWORD. In cluster and sentinel mode
# only the URL's scheme (rediss:// for TLS), user, password and database are used; the servers come from
# redis.env. Not part of any kustomization on purpose: create it yourself, e.g.
#
#   kubectl -n guardad create secret generic guardad-redis-auth \
#     --from-literal=url="rediss://default:$REDIS_PASSWORD@redis/0"
#
# or copy this file, replace the placeholders and `kubectl apply -f` it. Without the Secret, Redis is reached
# without a password over plain TCP. The gateway and logic read it at start: after a change,
# `kubectl -n guardad rollout restart deployment/gateway deployment/logic`.
apiVersion: v1
kind: Secret
metadata:
  name: guardad-redis-auth
  namespace: guardad
  labels:
    app.kubernetes.io/part-of: guardad
type: Opaque
stringData:
  url: rediss://default:REPLACE_WITH_THE_REDIS_PASSWORD@redis/0
  # sentinel-password: REPLACE_WITH_THE_SENTINELS_PASSWORD
