# The gateway's API keys: a keys file, one 'key tenant' pair per line ('#' comments), mounted at
# /etc/guardad/keys/api-keys (GUARDAD_GATEWAY_API_KEYS_FILE). Not part of kustomization.yaml on purpose: the
# gateway does not start until you create the Secret yourself, so no placeholder key is ever live.
#
#   printf '%s %s\n' "$(openssl rand -hex 32)" tenant-a > api-keys.txt
#   kubectl -n guardad create secret generic guardad-api-keys --from-file=api-keys=api-keys.txt
#
# or copy this file, replace the placeholder and `kubectl apply -f` it. Rotate by updating the Secret and
# restarting the gateway (`kubectl -n guardad rollout restart deployment/gateway`): the file is read at start.
apiVersion: v1
kind: Secret
metadata:
  name: guardad-api-keys
  namespace: guardad
  labels:
    app.kubernetes.io/part-of: guardad
type: Opaque
stringData:
  api-keys: |
    # key                               tenant
    REPLACE_WITH_A_LONG_RANDOM_KEY       tenant-a
