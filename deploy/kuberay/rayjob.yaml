# A KubeRay RayJob: creates a RayCluster like raycluster.yaml, runs one training on it with
# `sagmcs train --address auto` (the driver runs on the head pod and joins its Ray cluster), and
# deletes the cluster when the job ends. The run directory stays on the sagmcs-data claim.
#
#   kubectl create secret generic sagmcs-ray-token --from-literal=token="$(openssl rand -hex 32)"
#   kubectl create secret generic sagmcs-api-token --from-literal=token="$(openssl rand -hex 32)"
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#   kubectl logs -f job/sagmcs-train                      # the submitter: the trainer's output
#   kubectl port-forward svc/sagmcs-train 9100 50051     # metrics and gRPC while it runs
#
# --set services.bind_host=0.0.0.0 makes the endpoints listen on the pod's interface so the
# Service below reaches them (the default is loopback only). A non-loopback gRPC API needs a
# bearer token: the driver reads $SAGMCS_TOKEN (from the sagmcs-api-token secret on the head);
# clients pass it with `sagmcs query … --token`. Add `--num-learners 2` to the entrypoint (and
# scale learner-gpu to 2) for a data-parallel learner group of two GPUs.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: sagmcs-train
  labels:
    app.kubernetes.io/name: sagmcs
spec:
  entrypoint: >-
    sagmcs train --address auto --preset small --run-dir /data/runs/small
    --metrics-port 9100 --grpc-port 50051 --set services.bind_host=0.0.0.0
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  # The submitter pod runs `ray job submit`; KubeRay fills in its command. It needs the Ray
  # token to talk to the head's job API.
  submitterPodTemplate:
    spec:
      restartPolicy: Never
      containers:
        - name: ray-job-submitter
          image: sagmcs:latest
          imagePullPolicy: IfNotPresent
          env:
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef: {name: sagmcs-ray-token, key: token}
          resources:
            requests: {cpu: 200m, memory: 256Mi}
            limits: {cpu: "1", memory: 1Gi}
  rayClusterSpec:
    rayVersion: "2.61.0"          # must match `ray --version` in the image
    headGroupSpec:
      rayStartParams:             # values are strings (the CRD's map[string]string)
        dashboard-host: "0.0.0.0"
        object-store-memory: "1500000000"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: sagmcs
            app.kubernetes.io/instance: sagmcs-rayjob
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
                - name: SAGMCS_TOKEN      # the bearer token of the gRPC API (sagmcs train/serve)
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
            - name: data
              persistentVolumeClaim: {claimName: sagmcs-data}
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
              app.kubernetes.io/instance: sagmcs-rayjob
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
              app.kubernetes.io/instance: sagmcs-rayjob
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
# The job's endpoints on its head pod (the generated RayCluster's name is not known in advance,
# so the selector uses the pod label set above).
apiVersion: v1
kind: Service
metadata:
  name: sagmcs-train
  labels:
    app.kubernetes.io/name: sagmcs
spec:
  selector:
    app.kubernetes.io/instance: sagmcs-rayjob
    ray.io/node-type: head
  ports:
    - {name: metrics, port: 9100, targetPort: metrics}
    - {name: grpc, port: 50051, targetPort: grpc, appProtocol: grpc}
---
# The run directories; the same claim as raycluster.yaml (applying both is harmless).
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
