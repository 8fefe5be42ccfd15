# The learner: one pod that keeps the run directory on a volume, so that a pod that is evicted
# or crashes comes back and resumes from its newest checkpoint; the Service is the address the
# actor groups connect to. It trains on remote actors only (--actors 0).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: goalrl-runs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 10Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: goalrl-learner
  labels: {app: goalrl, role: learner}
spec:
  replicas: 1
  # Never two learners on one run directory.
  strategy: {type: Recreate}
  selector:
    matchLabels: {app: goalrl, role: learner}
  template:
    metadata:
      labels: {app: goalrl, role: learner}
    spec:
      # Time for the final checkpoint after SIGTERM.
      terminationGracePeriodSeconds: 60
      containers:
        - name: learner
          image: goalrl:latest
          imagePullPolicy: IfNotPresent
          ports:
            - {name: zenoh, containerPort: 7447}
          env:
            - {name: GOALRL_PORT, value: "7447"}
          command: [/bin/sh, -c]
          # Start the run, or resume it after a restart; once its budget is spent, mark it
          # DONE and idle, so that the pod is not restarted into a spent budget and the
          # volume can be read (kubectl cp goalrl-learner-...:/runs/run ./run).
          # The run's secret and learner certificate come from the Secret goalrl-learner-tls
          # (made by `goalrl credentials`, see kustomization.yaml), so that the actors' Secret
          # is signed by the same CA; the CA's key is not in the cluster.
          # GOALRL_RUN_DIR, GOALRL_CONFIG, GOALRL_CREDENTIALS and GOALRL_IDLE are for tests/deploy.rs.
          args:
            - |
              set -eu
              dir="${GOALRL_RUN_DIR:-/runs/run}"
              config="${GOALRL_CONFIG:-/config/config.toml}"
              creds="${GOALRL_CREDENTIALS:-/credentials}"
              listen="tls/0.0.0.0:${GOALRL_PORT:-7447}"
              idle() { if [ "${GOALRL_IDLE:-1}" = 1 ]; then exec sleep infinity; fi; exit 0; }
              mkdir -p "$dir"
              if [ -f "$dir/DONE" ]; then echo "goalrl: $dir is done; idling"; idle; fi
              [ -f "$dir/secret" ] || install -m 600 "$creds/secret" "$dir/secret"
              if [ ! -f "$dir/tls/learner.key" ]; then
                install -d -m 700 "$dir/tls"
                install -m 644 "$creds/ca.pem" "$creds/learner.pem" "$dir/tls/"
                install -m 600 "$creds/learner.key" "$dir/tls/"
              fi
              if ls "$dir"/checkpoints/ckpt-*.bin > /dev/null 2>&1; then
                set -- train --resume "$dir" --actors 0 --listen "$listen"
              else
                set -- train --config "$config" --run-dir "$dir" --actors 0 --listen "$listen"
              fi
              # sh does not pass SIGTERM on: forward it, so that the learner checkpoints.
              goalrl "$@" &
              pid=$!
              trap 'kill -TERM "$pid" 2> /dev/null' TERM INT
              status=0
              wait "$pid" || status=$?
              if kill -0 "$pid" 2> /dev/null; then status=0; wait "$pid" || status=$?; fi
              [ "$status" = 0 ] || exit "$status"
              touch "$dir/DONE"
              idle
          resources:
            requests: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: runs, mountPath: /runs}
            - {name: config, mountPath: /config, readOnly: true}
            - {name: credentials, mountPath: /credentials, readOnly: true}
            # iceoryx2 (learner ↔ gateway) needs more shared memory than a pod's default 64 MiB.
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: runs
          persistentVolumeClaim: {claimName: goalrl-runs}
        - name: config
          configMap: {name: goalrl-config}
        - name: credentials
          secret: {secretName: goalrl-learner-tls, defaultMode: 0400}
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: goalrl-learner
  labels: {app: goalrl, role: learner}
spec:
  selector: {app: goalrl, role: learner}
  ports:
    - {name: zenoh, port: 7447, targetPort: zenoh}
