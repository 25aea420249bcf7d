# A dataset of minimum-time optima solved by a Kubernetes Indexed Job: 16
# pods, each solving its shard (every 16th pair, from its completion index)
# into one shared volume, then a merge Job, created suspended, that is
# resumed once the Indexed Job has completed (docs/cluster.md):
#
#   kubectl apply -f docs/cluster/dataset-job.yaml
#   kubectl wait --for=condition=complete job/s3f-dataset --timeout=48h
#   kubectl patch job s3f-dataset-merge --type=merge -p '{"spec":{"suspend":false}}'
#
# The image must hold the `s3f` binary on its PATH (see docs/cluster.md).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: s3f-data
spec:
  accessModes: ["ReadWriteMany"]       # every pod writes its own shard file
  resources:
    requests:
      storage: 10Gi
---
apiVersion: batch/v1
kind: Job
metadata:
  name: s3f-dataset
spec:
  completionMode: Indexed
  completions: 16                      # the n of --shard i/n
  parallelism: 16
  backoffLimit: 48
  template:
    spec:
      restartPolicy: OnFailure         # a restarted pod resumes its own shard
      containers:
        - name: solve
          image: registry.example.com/s3f:latest
          env:
            - name: ROBOT
              value: trailer
            - name: COUNT                # pairs in the whole dataset (all shards)
              value: "32000"
            - name: SEED
              value: "201"
          command: ["/bin/sh", "-c"]
          # JOB_COMPLETION_INDEX (0..15) is set by the Job controller.
          args:
            - >-
              exec s3f dataset --robot "$ROBOT" --count "$COUNT" --seed "$SEED"
              --shard "$JOB_COMPLETION_INDEX/16" --out "/data/$ROBOT-$SEED"
              --threads 4 --resume
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: s3f-data
---
apiVersion: batch/v1
kind: Job
metadata:
  name: s3f-dataset-merge
spec:
  suspend: true                        # resumed after s3f-dataset completes
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: registry.example.com/s3f:latest
          env:                           # the same dataset as s3f-dataset's
            - name: ROBOT
              value: trailer
            - name: SEED
              value: "201"
          command: ["/bin/sh", "-c"]
          args:
            - >-
              s3f dataset merge --out "/data/$ROBOT-$SEED/merged" "/data/$ROBOT-$SEED" &&
              s3f dataset stats "/data/$ROBOT-$SEED/merged"
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: s3f-data
