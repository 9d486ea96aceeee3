# Revision: re-prompts the driving model (GUARDAD_REVISION_MODEL_URL) or falls back to a safe action.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: revision
  labels:
    app.kubernetes.io/name: revision
    app.kubernetes.io/component: revision
spec:
  replicas: 2
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  selector:
    matchLabels:
      app.kubernetes.io/name: revision
  template:
    metadata:
      labels:
        app.kubernetes.io/name: revision
        app.kubernetes.io/component: revision
    spec:
      automountServiceAccountToken: false
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: revision
          image: guardad
          imagePullPolicy: IfNotPresent
          args: ["serve", "revision"]
          env:
            - name: GUARDAD_HOST
              value: 0.0.0.0
            - name: GUARDAD_PORT
              value: "8080"
            - name: GUARDAD_GRPC_PORT
              value: "50051"
            - name: GUARDAD_REVISION_STRATEGY
              value: reprompt
            - name: GUARDAD_REVISION_MODEL_URL
              value: ""
            - name: GUARDAD_REVISION_MODEL_NAME
              value: default
          ports:
            - name: http
              containerPort: 8080
            - name: grpc
              containerPort: 50051
          startupProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 2
            failureThreshold: 30
          readinessProbe:
            httpGet:
              path: /health/ready
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 2
            failureThreshold: 3
          resources:
            requests:
              cpu: 100m
              memory: 128Mi
            limits:
              cpu: "1"
              memory: 512Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir: {}
---
# Internal: the gateway calls it over gRPC (GUARDAD_GATEWAY_REVISION_TARGET).
apiVersion: v1
kind: Service
metadata:
  name: revision
  labels:
    app.kubernetes.io/name: revision
spec:
  type: ClusterIP
  # Headless: DNS answers every ready pod, so the gateway's round_robin gRPC client (dns:/// target)
  # spreads its calls over all replicas instead of pinning one connection to one pod.
  clusterIP: None
  selector:
    app.kubernetes.io/name: revision
  ports:
    - name: http
      port: 8080
      targetPort: http
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
