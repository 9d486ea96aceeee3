# The public API (REST :8080, gRPC :50051). Stateless: any replica serves any step of any session.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: gateway
    app.kubernetes.io/component: api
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
      app.kubernetes.io/name: gateway
  template:
    metadata:
      labels:
        app.kubernetes.io/name: gateway
        app.kubernetes.io/component: api
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8080"
        prometheus.io/path: /metrics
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
              app.kubernetes.io/name: gateway
      containers:
        - name: gateway
          image: guardad
          imagePullPolicy: IfNotPresent
          args: ["serve", "gateway"]
          env:
            - name: GUARDAD_HOST
              value: 0.0.0.0
            - name: GUARDAD_PORT
              value: "8080"
            - name: GUARDAD_GRPC_PORT
              value: "50051"
            - name: GUARDAD_GATEWAY_LOGIC_TARGET
              value: dns:///logic:50051
            - name: GUARDAD_GATEWAY_PERCEPTION_TARGET
              value: dns:///perception:50051
            - name: GUARDAD_GATEWAY_REVISION_TARGET
              value: dns:///revision:50051
            # Per call to logic / perception; revision is bounded by its own deadline.
            - name: GUARDAD_GATEWAY_REMOTE_TIMEOUT_S
              value: "1.0"
            # The decision inspector's history, shared by every gateway replica.
            - name: GUARDAD_GATEWAY_HISTORY_STORE
              value: redis
            - name: GUARDAD_GATEWAY_HISTORY_REDIS_URL
              value: redis://redis:6379/0
            - name: GUARDAD_GATEWAY_API_KEYS_FILE
              value: /etc/guardad/keys/api-keys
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
          # Ready = this process can answer steps (the logic (in process, or the logic service) and perception loaded). Redis being down is no reason to
          # leave the Service: steps are then answered degraded. Dependencies are /health/deps and the
          # guardad_dependency_up metric (alert GuardADDependencyDown), never a probe.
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
          lifecycle:
            preStop:
              # Give endpoints time to drop this pod before it stops accepting requests.
              exec:
                command: ["sleep", "5"]
          resources:
            requests:
              cpu: 250m
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
            - name: api-keys
              mountPath: /etc/guardad/keys
              readOnly: true
      volumes:
        - name: tmp
          emptyDir: {}
        # Created by you, not by kustomize (see secret-api-keys.example.yaml); the gateway waits for it.
        - name: api-keys
          secret:
            secretName: guardad-api-keys
            defaultMode: 0440
---
# Expose it outside the cluster with an Ingress / Gateway (gRPC needs HTTP/2) or a LoadBalancer.
apiVersion: v1
kind: Service
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: gateway
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: gateway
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
  name: gateway
  labels:
    app.kubernetes.io/name: gateway
spec:
  scaleTargetRef:
    apiVersion: apps/v1
    kind: Deployment
    name: gateway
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
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: gateway
  labels:
    app.kubernetes.io/name: gateway
spec:
  minAvailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: gateway
