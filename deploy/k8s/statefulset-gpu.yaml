# GPU variant: the image built from the same sources on a CUDA base with a CUDA LibTorch
# (deploy/README.md), scheduled on GPU nodes. Differences from statefulset.yaml: image,
# HITPR_DEVICE, the nvidia.com/gpu resource, the node selector and toleration.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: hitpr-gpu
  labels: {app.kubernetes.io/name: hitpr, hitpr/variant: gpu}
spec:
  serviceName: hitpr-headless
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: hitpr, hitpr/variant: gpu}
  template:
    metadata:
      labels: {app.kubernetes.io/name: hitpr, hitpr/variant: gpu}
    spec:
      securityContext: {runAsNonRoot: true, runAsUser: 10001, fsGroup: 10001}
      terminationGracePeriodSeconds: 45
      nodeSelector:
        nvidia.com/gpu.present: "true"
      tolerations:
        - {key: nvidia.com/gpu, operator: Exists, effect: NoSchedule}
      containers:
        - name: hitpr-server
          image: hitpr:gpu
          args: ["--config", "/etc/hitpr/hitpr.yaml"]
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9464}
          env:
            - {name: HITPR_SERVER, value: "127.0.0.1:50051"}
            - {name: HITPR_DEVICE, value: "cuda:0"}
          resources:
            requests: {cpu: "2", memory: 8Gi, nvidia.com/gpu: 1}
            limits: {cpu: "4", memory: 16Gi, nvidia.com/gpu: 1}
          startupProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 5
            failureThreshold: 60
          readinessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 10
          livenessProbe:
            exec: {command: ["hitpr", "health"]}
            periodSeconds: 20
            failureThreshold: 3
          volumeMounts:
            - {name: data, mountPath: /var/lib/hitpr}
            - {name: config, mountPath: /etc/hitpr/hitpr.yaml, subPath: hitpr.yaml, readOnly: true}
            - {name: tokens, mountPath: /etc/hitpr/tokens, readOnly: true}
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
