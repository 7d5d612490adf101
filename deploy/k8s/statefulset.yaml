# One map-server replica owning its store (SQLite on a PersistentVolumeClaim). Scale out by
# sharding maps across StatefulSets (deploy/README.md), not by raising replicas of one store.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hitpr
  labels: {app.kubernetes.io/name: hitpr}
spec:
  serviceName: hitpr-headless
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: hitpr}
  template:
    metadata:
      labels: {app.kubernetes.io/name: hitpr}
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
          resources:
            requests: {cpu: "2", memory: 4Gi}
            limits: {cpu: "4", memory: 8Gi}
          startupProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 5
            failureThreshold: 60       # model load and index rebuild: up to 5 min
          readinessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 10
            timeoutSeconds: 5
          livenessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 20
            timeoutSeconds: 5
            failureThreshold: 3
          volumeMounts:
            - {name: data, mountPath: /var/lib/hitpr}
            - {name: config, mountPath: /etc/hitpr/hitpr.yaml, subPath: hitpr.yaml, readOnly: true}
            - {name: tokens, mountPath: /etc/hitpr/tokens, readOnly: true}
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
      volumes:
        - name: config
          configMap: {name: hitpr-config}
        - name: tokens
          secret: {secretName: hitpr-tokens}
  volumeClaimTemplates:
    - metadata: {name: data}
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 20Gi}
