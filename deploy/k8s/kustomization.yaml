# goalrl on Kubernetes: one learner (Deployment + Service, its run directory on a volume) and
# actor groups as an Indexed Job, each group `goalrl actors --connect` to the learner's Service.
# The run's secret and TLS credentials are made first, outside the cluster; the CA's key stays
# there (creds/tls/ca.key), the learner and the actors get only what they present:
#   goalrl credentials creds
#   kubectl create secret generic goalrl-learner-tls --from-file=creds/secret --from-file=creds/tls/ca.pem --from-file=creds/tls/learner.pem --from-file=creds/tls/learner.key
#   kubectl create secret generic goalrl-actor-host --from-file=creds/tls/actor-host
#   kubectl apply -k deploy/k8s
#   kubectl logs -f deployment/goalrl-learner
# The image: deploy/Dockerfile (docker build -t goalrl:latest -f deploy/Dockerfile .), pushed
# where the cluster pulls from. The experiment: config.toml here (any of configs/*.toml).
# Checked without a cluster by tests/deploy.rs (rendered, cross-referenced, the learner's
# script run for real) and, where kubectl is installed, `kubectl kustomize deploy/k8s`.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - learner.yaml
  - actors.yaml
configMapGenerator:
  - name: goalrl-config
    files:
      - config.toml
generatorOptions:
  disableNameSuffixHash: true
