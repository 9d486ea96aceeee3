apiVersion: v1
kind: Namespace
metadata:
  name: guardad
  labels:
    app.kubernetes.io/part-of: guardad
