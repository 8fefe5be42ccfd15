# The actor groups: an Indexed Job of `parallelism` pods, each a group of `--count` actor
# processes that joins the learner through its Service (group name actors-<index>, so that a
# restarted pod gets its actor ids back). config.toml's run.remote_actors must be at least
# parallelism × --count. A group waits up to --timeout-s for the learner and rejoins by itself
# if it loses it; a group that gives up fails its pod, which the Job restarts. The Job completes
# when the learner's budget is spent (the learner tells each group to stop).
apiVersion: batch/v1
kind: Job
metadata:
  name: goalrl-actors
  labels: {app: goalrl, role: actors}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 20
  template:
    metadata:
      labels: {app: goalrl, role: actors}
    spec:
      restartPolicy: OnFailure
      containers:
        - name: actors
          image: goalrl:latest
          imagePullPolicy: IfNotPresent
          command: [goalrl]
          args:
            - actors
            - --connect
            - tls/goalrl-learner:7447
            - --count
            - "2"
            # The Secret goalrl-actor-host: a copy of `goalrl credentials`' tls/actor-host.
            - --credentials
            - /credentials
            - --group
            - actors-$(JOB_COMPLETION_INDEX)
            - --run-dir
            - /work/group
            - --timeout-s
            - "300"
          env:
            # Set by the Job controller too; declared so that $(...) in args expands it.
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
          resources:
            requests: {cpu: "2", memory: 1Gi}
          volumeMounts:
            - {name: credentials, mountPath: /credentials, readOnly: true}
            - {name: work, mountPath: /work}
            - {name: shm, mountPath: /dev/shm}
      volumes:
        - name: credentials
          secret: {secretName: goalrl-actor-host, defaultMode: 0400}
        - name: work
          emptyDir: {}
        - name: shm
          emptyDir: {medium: Memory, sizeLimit: 1Gi}
