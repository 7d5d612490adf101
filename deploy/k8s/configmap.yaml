apiVersion: v1
kind: ConfigMap
metadata:
  name: hitpr-config
  labels: {app.kubernetes.io/name: hitpr}
data:
  # Every hitpr-server option (hitpr-server --help); keys as in its YAML file.
  hitpr.yaml: |
    listen: 0.0.0.0:50051
    metrics_listen: 0.0.0.0:9464
    data_dir: /var/lib/hitpr
    tokens_file: /etc/hitpr/tokens/tokens.txt
    threads: 4
    max_batch_size: 16
    max_queue_requests: 256
    slow_request_ms: 1000
    drain_timeout_s: 30
    log_level: info
