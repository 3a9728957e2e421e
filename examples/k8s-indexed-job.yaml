# `wint3r batch` as a Kubernetes Indexed Job: pod I of N runs sequences I, I+N, I+2N, … of the
# manifest (`--shard auto` reads JOB_COMPLETION_INDEX, and the count from WINT3R_SHARD_COUNT,
# which must equal `completions`). Each pod writes its own batch.I-of-N.json; a pod that is
# retried redoes only its incomplete sequences (`--resume`). See docs/batch.md for N and the
# resources (2 cores; memory by model directory).
apiVersion: batch/v1
kind: Job
metadata:
  name: wint3r-batch
spec:
  completionMode: Indexed
  completions: 8        # N: the number of shards
  parallelism: 8        # how many run at once
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: wint3r
          image: registry.example.com/wint3r:latest   # an image holding target/release/wint3r
          env:
            - name: WINT3R_SHARD_COUNT
              value: "8"  # = completions
          command:
            - wint3r
            - batch
            - /data/manifest.csv
            - --out-root
            - /data/out
            - --models
            - /models/wint3r-int8
            - --shard
            - auto
            - --resume
            - --threads
            - "2"
            - --cache-dir
            - /cache/wint3r
          resources:
            requests: {cpu: "2", memory: 3Gi}   # full-int8; full fp32: 5Gi; OpenVINO bf16: 11Gi
            limits: {cpu: "2", memory: 3Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: models, mountPath: /models, readOnly: true}
            - {name: cache, mountPath: /cache}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: wint3r-data}      # ReadWriteMany: all pods write here
        - name: models
          persistentVolumeClaim: {claimName: wint3r-models}
        - name: cache
          emptyDir: {}
