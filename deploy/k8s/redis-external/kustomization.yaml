# Redis outside the cluster: a managed or self-run Redis Cluster or Sentinel set-up, no Redis pod. Its
# endpoints are settings (redis.env, generated into the guardad-redis ConfigMap the gateway and logic read);
# its credentials and TLS go in the guardad-redis-auth Secret, which you create (secret-redis.example.yaml),
# never in these files. Choose it in deploy/k8s/kustomization.yaml's `components:`.
apiVersion: kustomize.config.k8s.io/v1alpha1
kind: Component
configMapGenerator:
  - name: guardad-redis
    envs:
      - redis.env
