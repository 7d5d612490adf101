apiVersion: v1
kind: Service
metadata:
  name: hitpr
  labels: {app.kubernetes.io/name: hitpr}
  annotations:
    prometheus.io/scrape: "true"
    prometheus.io/port: "9464"
    prometheus.io/path: /metrics
spec:
  selector: {app.kubernetes.io/name: hitpr}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc, protocol: TCP, appProtocol: grpc}
    - {name: metrics, port: 9464, targetPort: metrics, protocol: TCP}
---
# Headless service for the StatefulSet's stable pod names (hitpr-0.hitpr-headless).
apiVersion: v1
kind: Service
metadata:
  name: hitpr-headless
  labels: {app.kubernetes.io/name: hitpr}
spec:
  clusterIP: None
  selector: {app.kubernetes.io/name: hitpr}
  ports:
    - {name: grpc, port: 50051, targetPort: grpc}
