# One-shot bulk ingest of a dataset on a PersistentVolumeClaim into map "default".
# Resumable: rerunning skips what is already stored (idempotency keys).
apiVersion: batch/v1
kind: Job
metadata:
  name: hitpr-ingest
  labels: {app.kubernetes.io/name: hitpr-ingest}
spec:
  backoffLimit: 4
  template:
    spec:
      restartPolicy: OnFailure
      securityContext: {runAsNonRoot: true, runAsUser: 10001}
      containers:
        - name: ingest
          image: hitpr:latest
          command: ["hitpr", "ingest", "--map", "default", "--format", "kitti-bev", "/data"]
          env:
            - {name: HITPR_SERVER, value: "hitpr:50051"}
            - name: HITPR_TOKEN
              valueFrom:
                secretKeyRef: {name: hitpr-ingest-token, key: token}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: dataset, mountPath: /data, readOnly: true}
      volumes:
        - name: dataset
          persistentVolumeClaim: {claimName: hitpr-dataset, readOnly: true}
