# Replicas over PostgreSQL (docs/replicas.md): any number of stateless hitpr-server pods on one
# store. Each follows the store's change feed into its in-memory indexes and is ready only
# after its first catch-up (`hitpr health` answers SERVING then), so a new pod takes traffic
# with every map. Scaled by the descriptor queue depth (HorizontalPodAutoscaler below; the
# Pods metric hitpr_queue_depth comes from Prometheus through prometheus-adapter).
#   kubectl create secret generic hitpr-store \
#     --from-literal=url='postgresql://hitpr:PASSWORD@hitpr-postgres:5432/hitpr'
#   kubectl apply -f deploy/k8s/configmap.yaml -f deploy/k8s/postgres.yaml -f deploy/k8s/replicas.yaml
# Clients reach every replica through the Service hitpr-replicas; a gRPC client balances per
# call with `dns:///hitpr-replicas-headless:50051` (MapClient and `hitpr` do: round_robin).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: hitpr-replicas
  labels: {app.kubernetes.io/name: hitpr-replicas}
spec:
  replicas: 3
  selector:
    matchLabels: {app.kubernetes.io/name: hitpr-replicas}
  strategy:
    rollingUpdate: {maxUnavailable: 0, maxSurge: 1}   # a new pod is ready (caught up) first
  template:
    metadata:
      labels: {app.kubernetes.io/name: hitpr-replicas}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        fsGroup: 10001
      terminationGracePeriodSeconds: 45   # drain_timeout_s 30 + margin
      containers:
        - name: hitpr-server
          image: hitpr:latest
          args: ["--config", "/etc/hitpr/hitpr.yaml"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          env:
            - {name: HITPR_SERVER, value: "127.0.0.1:50051"}   # for the `hitpr health` probes
            - name: HITPR_STORE   # the password stays in the Secret; the server logs it as ***
              valueFrom:
                secretKeyRef: {name: hitpr-store, key: url}
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi}
          startupProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 5
            failureThreshold: 60       # model load, index rebuild and catch-up: up to 5 min
          readinessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 5
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 6        # NOT_SERVING while PostgreSQL fails over: not fatal
          volumeMounts:
            - {name: data, mountPath: /var/lib/hitpr}
            - {name: config, mountPath: /etc/hitpr/hitpr.yaml, subPath: hitpr.yaml, readOnly: true}
            - {name: tokens, mountPath: /etc/hitpr/tokens, readOnly: true}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
      volumes:
        - name: data            # nothing durable here: the store is PostgreSQL
          emptyDir: {}
        - name: config
          configMap: {name: hitpr-config}
        - name: tokens
          secret: {secretName: hitpr-tokens}
---
apiVersion: v1
kind: Service
metadata:
  name: hitpr-replicas
  labels: {app.kubernetes.io/name: hitpr-replicas}
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9464"
    prometheus.io/path: /metrics
spec:
  selector: {app.kubernetes.io/name: hitpr-replicas}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, protocol: TCP, appProtocol: grpc}
    - {name: metrics, port: 9464, targetPort: metrics, protocol: TCP}
---
# Headless: one DNS record per ready pod, for clients that balance per call.
apiVersion: v1
kind: Service
metadata:
  name: hitpr-replicas-headless
  labels: {app.kubernetes.io/name: hitpr-replicas}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: hitpr-replicas}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
---
apiVersion: autoscaling/v2
kind: HorizontalPodAutoscaler
metadata:
  name: hitpr-replicas
  labels: {app.kubernetes.io/name: hitpr-replicas}
spec:
  scaleTargetRef: {apiVersion: apps/v1, kind: Deployment, name: hitpr-replicas}
  minReplicas: 2
  maxReplicas: 10
  metrics:
    - type: Pods
      pods:
        metric: {name: hitpr_queue_depth}
        target: {type: AverageValue, averageValue: "8"}   # descriptor requests waiting per pod
  behavior:
    scaleDown: {stabilizationWindowSeconds: 300}
