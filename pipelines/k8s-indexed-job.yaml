# canopy's scale-out chain on Kubernetes (issue 12 item 4; README "Scale-out"), the counterpart
# of pipelines/slurm-array.sh:
#
#   ingest Indexed Job (--shard i/N) -> ingest join -> canon Indexed Job (--shard i/N) -> canon join
#
# Kubernetes has no `afterok` between Jobs: apply each step when the one before completed
# (a failed Job never reaches condition=complete, so the chain stops there):
#
#   f=pipelines/k8s-indexed-job.yaml
#   for step in ingest ingest-join canon canon-join; do
#     kubectl apply -f $f -l canopy/step=$step
#     kubectl wait --for=condition=complete --timeout=24h job/canopy-$step || break
#   done
#
# Every pod mounts one ReadWriteMany volume (claim `canopy-data`): the bags under /data/bags,
# the datasets and their caches under /data/out. Bags are named relative to /data/bags
# (--input-root), so the datasets are those of a single-machine run. The pipeline file comes
# from the ConfigMap `canopy-pipeline` (key pipeline.toml). The image is yours: any image with
# canopy-ingest and canopy-canon on PATH. N = 4 below (completions, parallelism and --shard's
# N must agree: change all three).
apiVersion: batch/v1
kind: Job
metadata:
  name: canopy-ingest
  labels: {canopy/step: ingest}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: ingest
          image: canopy:latest
          # JOB_COMPLETION_INDEX (0..N-1) is set by Kubernetes in every pod of an Indexed Job.
          command: [canopy-ingest]
          args: [--pipeline, /config/pipeline.toml, -o, /data/out/clouds,
                 --input-root, /data/bags, --jobs, "1", --quiet,
                 --shard, "$(JOB_COMPLETION_INDEX)/4"]
          resources: {requests: {cpu: "1"}}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /config, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: canopy-data}
        - name: config
          configMap: {name: canopy-pipeline}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: canopy-ingest-join
  labels: {canopy/step: ingest-join}
spec:
  completions: 1
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: join
          image: canopy:latest
          # Reads the shards' manifests and parts only; one join at a time (a lock in the cache).
          command: [canopy-ingest]
          args: [--pipeline, /config/pipeline.toml, -o, /data/out/clouds, --join, --quiet]
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /config, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: canopy-data}
        - name: config
          configMap: {name: canopy-pipeline}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: canopy-canon
  labels: {canopy/step: canon}
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimit: 4
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: canon
          image: canopy:latest
          command: [canopy-canon]
          args: [--pipeline, /config/pipeline.toml, -o, /data/out/canonical,
                 /data/out/clouds, --quiet, --shard, "$(JOB_COMPLETION_INDEX)/4"]
          resources: {requests: {cpu: "1"}}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /config, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: canopy-data}
        - name: config
          configMap: {name: canopy-pipeline}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: canopy-canon-join
  labels: {canopy/step: canon-join}
spec:
  completions: 1
  backoffLimit: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: join
          image: canopy:latest
          command: [canopy-canon]
          args: [--pipeline, /config/pipeline.toml, -o, /data/out/canonical,
                 /data/out/clouds, --join, --quiet]
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: config, mountPath: /config, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: canopy-data}
        - name: config
          configMap: {name: canopy-pipeline}
