# PostgreSQL for the replicas (a single instance; for a replicated one use an operator, e.g.
# the CloudNativePG Cluster in deploy/README.md, and point the hitpr-store Secret at its
# read-write service). hitpr creates its own tables (prefixed hitpr_) at start.
#   kubectl create secret generic hitpr-postgres --from-literal=password=PASSWORD
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hitpr-postgres
  labels: {app.kubernetes.io/name: hitpr-postgres}
spec:
  serviceName: hitpr-postgres
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: hitpr-postgres}
  template:
    metadata:
      labels: {app.kubernetes.io/name: hitpr-postgres}
    spec:
      securityContext:
        runAsNonRoot: true
        runAsUser: 999
        fsGroup: 999
      containers:
        - name: postgres
          image: postgres:15-bookworm
          ports:
            - {name: postgres, containerPort: 5432}
          env:
            - {name: POSTGRES_USER, value: hitpr}
            - {name: POSTGRES_DB, value: hitpr}
            - {name: PGDATA, value: /var/lib/postgresql/data/pgdata}
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef: {name: hitpr-postgres, key: password}
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          readinessProbe:
            exec: {command: ["pg_isready", "-U", "hitpr", "-d", "hitpr"]}
            periodSeconds: 5
          livenessProbe:
            exec: {command: ["pg_isready", "-U", "hitpr", "-d", "hitpr"]}
            periodSeconds: 20
          volumeMounts:
            - {name: pgdata, mountPath: /var/lib/postgresql/data}
  volumeClaimTemplates:
    - metadata: {name: pgdata}
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 50Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: hitpr-postgres
  labels: {app.kubernetes.io/name: hitpr-postgres}
spec:
  selector: {app.kubernetes.io/name: hitpr-postgres}
  ports:
    - {name: postgres, port: 5432, targetPort: postgres}
