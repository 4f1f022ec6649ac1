# The paper's lifelong experiment (Fig. 6) over 3 seeds as a Kubernetes Indexed Job: 3 pods, one
# shard each (JOB_COMPLETION_INDEX 0..2 with --shards 3), sharing one S3 store whose settings
# come from the Secret below. Apply with
#   kubectl apply -f examples/kubernetes/lifelong-job.yaml
# and, once the Job completed, gather with the `lfrl-lifelong-collect` Job at the end.
apiVersion: v1
kind: Secret
metadata:
  name: lfrl-s3
type: Opaque
stringData:
  # The variables lfrl's store reads (docs/cloud.md). Replace the placeholders, or create the
  # Secret with `kubectl create secret generic lfrl-s3 --from-env-file=s3.env` instead.
  AWS_ACCESS_KEY_ID: "REPLACE-ME"
  AWS_SECRET_ACCESS_KEY: "REPLACE-ME"
  AWS_REGION: "us-east-1"
  # Off AWS (MinIO, SeaweedFS, Ceph): the endpoint, and AWS_ALLOW_HTTP for a plain-HTTP one.
  AWS_ENDPOINT_URL: "http://minio.storage.svc:9000"
  AWS_ALLOW_HTTP: "true"
---
apiVersion: batch/v1
kind: Job
metadata:
  name: lfrl-lifelong
spec:
  completionMode: Indexed
  completions: 3
  parallelism: 3
  # A pod that fails is started again: it runs nothing its shard recorded before.
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: ghcr.io/example/lfrl:latest # an image with the lfrl binary on PATH
          args:
            - lifelong
            - --seeds=3
            - --steps=100000
            - --threads=4
            - --shards=3 # = completions: with JOB_COMPLETION_INDEX, shard index + 1 of 3
            - --store=s3://lfrl-experiments/lifelong-1
            - --out=/work/out
            - -q
          envFrom:
            - secretRef:
                name: lfrl-s3
          resources:
            requests:
              cpu: "4"
              memory: 2Gi
          volumeMounts:
            - name: out
              mountPath: /work
      volumes:
        - name: out
          emptyDir: {}
---
# Run after lfrl-lifelong completed (or at any time, for a view labelled partial). Its files are
# in the pod's /work/collected; mount a volume there to keep them.
apiVersion: batch/v1
kind: Job
metadata:
  name: lfrl-lifelong-collect
spec:
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: collect
          image: ghcr.io/example/lfrl:latest
          args:
            - lifelong
            - --seeds=3
            - --steps=100000
            - --collect
            - --shards=3
            - --store=s3://lfrl-experiments/lifelong-1
            - --out=/work/collected
            - -q
          envFrom:
            - secretRef:
                name: lfrl-s3
