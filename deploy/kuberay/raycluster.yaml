# A long-lived KubeRay RayCluster running the sagmcs image (deploy/Dockerfile), plus a Service for
# the training service's endpoints. Submit training to it with
#   kubectl exec -it <head pod> -- sagmcs train --address auto --preset small \
#       --run-dir /data/runs/small --metrics-port 9100 --grpc-port 50051 \
#       --set services.bind_host=0.0.0.0    # the token: $SAGMCS_TOKEN
# or use rayjob.yaml, which creates a cluster like this one per job. See deploy/README.md.
#
# Prerequisites: the KubeRay operator (>= 1.1, apiVersion ray.io/v1), the image loaded into the
# cluster (kind load docker-image sagmcs:latest), the Ray token secret
#   kubectl create secret generic sagmcs-ray-token --from-literal=token="$(openssl rand -hex 32)"
# and the gRPC API's bearer token secret
#   kubectl create secret generic sagmcs-api-token --from-literal=token="$(openssl rand -hex 32)"
# and the claim at the end of this file.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: sagmcs
  labels:
    app.kubernetes.io/name: sagmcs
spec:
  rayVersion: "2.61.0"            # must match `ray --version` in the image
  headGroupSpec:
    rayStartParams:               # values are strings (the CRD's map[string]string)
      dashboard-host: "0.0.0.0"
      object-store-memory: "1500000000"
    template:
      metadata:
        labels:
          app.kubernetes.io/name: sagmcs
          app.kubernetes.io/instance: sagmcs-raycluster
        annotations:
          prometheus.io/scrape: "true"
          prometheus.io/port: "9100"
          prometheus.io/path: /metrics
      spec:
        securityContext:
          runAsUser: 1000
          runAsGroup: 1000
          fsGroup: 1000
        containers:
          - name: ray-head
            image: sagmcs:latest
            imagePullPolicy: IfNotPresent
            env:
              - name: RAY_USAGE_STATS_ENABLED
                value: "0"
              - name: RAY_AUTH_TOKEN
                valueFrom:
                  secretKeyRef: {name: sagmcs-ray-token, key: token}
              - name: SAGMCS_TOKEN        # the bearer token of the gRPC API (sagmcs train/serve)
                valueFrom:
                  secretKeyRef: {name: sagmcs-api-token, key: token}
            ports:
              - {name: gcs-server, containerPort: 6379}
              - {name: dashboard, containerPort: 8265}
              - {name: client, containerPort: 10001}
              - {name: metrics, containerPort: 9100}
              - {name: grpc, containerPort: 50051}
            resources:
              requests: {cpu: "2", memory: 6Gi}
              limits: {cpu: "2", memory: 6Gi}
            volumeMounts:
              - {name: data, mountPath: /data}
              - {name: dshm, mountPath: /dev/shm}
            lifecycle:
              preStop:
                exec:
                  command: ["/bin/sh", "-c", "ray stop"]
        volumes:
          # The run directory (config, checkpoints, evaluations.jsonl) lives under /data/runs.
          - name: data
            persistentVolumeClaim: {claimName: sagmcs-data}
          # Ray's object store lives in /dev/shm; the container default (64 MiB) is too small.
          - name: dshm
            emptyDir: {medium: Memory, sizeLimit: 2Gi}
  workerGroupSpecs:
    - groupName: rollout
      replicas: 2
      minReplicas: 1
      maxReplicas: 4
      rayStartParams:
        object-store-memory: "1000000000"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: sagmcs
            app.kubernetes.io/instance: sagmcs-raycluster
        spec:
          securityContext:
            runAsUser: 1000
            runAsGroup: 1000
            fsGroup: 1000
          containers:
            - name: ray-worker
              image: sagmcs:latest
              imagePullPolicy: IfNotPresent
              env:
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
                - name: RAY_AUTH_TOKEN
                  valueFrom:
                    secretKeyRef: {name: sagmcs-ray-token, key: token}
              resources:
                requests: {cpu: "2", memory: 4Gi}
                limits: {cpu: "2", memory: 4Gi}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
              lifecycle:
                preStop:
                  exec:
                    command: ["/bin/sh", "-c", "ray stop"]
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 1Gi}
    - groupName: learner-gpu
      # The learner's GPU node: learning.device=auto (the default) puts the Ray learner on it when
      # the cluster has a GPU; rollout actors and the evaluator stay on CPU workers. Needs the CUDA
      # build of the image (deploy/Dockerfile with TORCH_CUDA=1, tagged sagmcs:cuda) and the NVIDIA
      # device plugin; scale it to 1 to use it. A learner group (`--num-learners N`, i.e.
      # services.num_learners) asks one GPU per learner: scale it to N (NCCL between the pods).
      replicas: 0
      minReplicas: 0
      maxReplicas: 4
      rayStartParams:
        object-store-memory: "1000000000"
        num-gpus: "1"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: sagmcs
            app.kubernetes.io/instance: sagmcs-raycluster
        spec:
          securityContext:
            runAsUser: 1000
            runAsGroup: 1000
            fsGroup: 1000
          containers:
            - name: ray-worker
              image: sagmcs:cuda
              imagePullPolicy: IfNotPresent
              env:
                - name: RAY_USAGE_STATS_ENABLED
                  value: "0"
                - name: RAY_AUTH_TOKEN
                  valueFrom:
                    secretKeyRef: {name: sagmcs-ray-token, key: token}
              resources:
                requests: {cpu: "4", memory: 16Gi, nvidia.com/gpu: 1}
                limits: {cpu: "4", memory: 16Gi, nvidia.com/gpu: 1}
              volumeMounts:
                - {name: dshm, mountPath: /dev/shm}
              lifecycle:
                preStop:
                  exec:
                    command: ["/bin/sh", "-c", "ray stop"]
          volumes:
            - name: dshm
              emptyDir: {medium: Memory, sizeLimit: 1Gi}
---
# The training service's endpoints on the head pod, where `sagmcs train` runs.
apiVersion: v1
kind: Service
metadata:
  name: sagmcs
  labels:
    app.kubernetes.io/name: sagmcs
spec:
  selector:
    app.kubernetes.io/instance: sagmcs-raycluster
    ray.io/node-type: head
  ports:
    - {name: metrics, port: 9100, targetPort: metrics}
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
---
# The run directories. ReadWriteOnce suffices while only the head pod mounts it.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: sagmcs-data
  labels:
    app.kubernetes.io/name: sagmcs
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests:
      storage: 10Gi
