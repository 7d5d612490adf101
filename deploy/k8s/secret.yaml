# Example only: create the real one with
#   kubectl create secret generic hitpr-tokens --from-file=tokens.txt=deploy/tokens.txt
apiVersion: v1
kind: Secret
metadata:
  name: hitpr-tokens
  labels: {app.kubernetes.io/name: hitpr}
type: Opaque
stringData:
  tokens.txt: |
    # NAME SCOPE TOKEN (read < write < admin)
    ops admin REPLACE-WITH-openssl-rand-hex-24-ops
    mapper write REPLACE-WITH-openssl-rand-hex-24-mapper
    robots read REPLACE-WITH-openssl-rand-hex-24-robots
