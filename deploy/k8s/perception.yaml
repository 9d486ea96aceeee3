# Frames -> entities (the CenterNet detector is baked into the image). Stateless; CPU bound: scale on CPU.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: perception
    app.kubernetes.io/component: perception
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
      app.kubernetes.io/name: perception
  template:
    metadata:
      labels:
        app.kubernetes.io/name: perception
        app.kubernetes.io/component: perception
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
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: perception
      containers:
        - name: perception
          image: guardad
          imagePullPolicy: IfNotPresent
          args: ["serve", "perception"]
          env:
            - name: GUARDAD_HOST
              value: 0.0.0.0
            - name: GUARDAD_PORT
              value: "8080"
            - name: GUARDAD_GRPC_PORT
              value: "50051"
            - name: GUARDAD_PERCEPTION_THREADS
              value: "1"
            - name: GUARDAD_PERCEPTION_WORKERS
              value: "2"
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
              cpu: 1
              memory: 512Mi
            limits:
              cpu: "2"
              memory: 1536Mi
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
# Internal: the gateway calls it over gRPC (GUARDAD_GATEWAY_PERCEPTION_TARGET).
apiVersion: v1
kind: Service
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: perception
spec:
  type: ClusterIP
  # Headless: DNS answers every ready pod, so the gateway's round_robin gRPC client (dns:/// target)
  # spreads its calls over all replicas instead of pinning one connection to one pod.
  clusterIP: None
  selector:
    app.kubernetes.io/name: perception
  ports:
    - name: http
      port: 8080
      targetPort: http
      appProtocol: http
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: kubernetes.io/h2c
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: perception
  labels:
    app.kubernetes.io/name: perception
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: perception
  minReplicas: 2
  maxReplicas: 20
  metrics:
    - type: Resource
      resource:
        name: cpu
        target:
          type: Utilization
          averageUtilization: 70
  behavior:
    scaleDown:
      stabilizationWindowSeconds: 300
