# SILO on Kubernetes with KubeRay (optional; docs/distributed.md). Needs the KubeRay operator
# (ray.io/v1 CRDs), the image from deploy/Dockerfile pushed to a registry you can pull from, and:
#
#   kubectl create secret generic silo-secrets \
#     --from-literal=SILO_REDIS_PASSWORD=$(openssl rand -hex 16) \
#     --from-literal=SILO_GRPC_TOKEN=$(openssl rand -hex 16) \
#     --from-literal=RAY_AUTH_TOKEN=$(openssl rand -hex 32)
#   # a Redis >= 7 reachable as silo-redis:6379 started with deploy/redis.conf and
#   #   --requirepass $SILO_REDIS_PASSWORD (e.g. a StatefulSet with a PVC for /data)
#   # a ReadWriteOnce PVC `silo-runs` (run folders) and a PVC / volume `silo-data` holding
#   #   <task>-train.h5 and <task>-test.h5 (made by `silo demos generate`)
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#
# Ray >= 2.61 requires a cluster token: every pod (head, workers, the job submitter) reads
# RAY_AUTH_TOKEN from the secret; `kubectl get secret silo-secrets -o jsonpath='{.data.RAY_AUTH_TOKEN}'
# | base64 -d` gives it to a `ray job submit` / `ray job logs` outside the cluster.
# The job's driver (services.train) runs on the head pod, with the learner as its child process;
# the RolloutWorker / Evaluator actors run on the worker pods and reach the learner's weight
# service at the head pod's IP (--host $(POD_IP), port 50051) with the bearer token. Prometheus:
# scrape the pods on 9100 (learner), 9101 (replay), 9102 (evaluator), 9110+ (actors), or read
# /runs/<run>/prometheus_targets.json.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: silo-obstacle-push
spec:
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  backoffLimit: 2 # a new attempt resumes the run (--auto-resume)
  submitterPodTemplate: # the pod that runs `ray job submit`: it needs the token too
    spec:
      restartPolicy: Never
      containers:
        - name: ray-job-submitter
          image: silo:latest
          envFrom:
            - secretRef:
                name: silo-secrets
  entrypoint: >-
    python -m services.train --ray-address auto
    --redis-url redis://silo-redis:6379/0 --host $POD_IP --metrics-host 0.0.0.0
    --task obstacle-push --steps 200000 --actors 8
    --train-demos /data/obstacle-push-train.h5 --eval-demos /data/obstacle-push-test.h5
    --out /runs/obstacle-push --auto-resume --no-progress
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
        num-cpus: "1" # the learner process; actors go to the workers
      template:
        spec:
          containers:
            - name: ray-head
              image: silo:latest
              env:
                - name: POD_IP
                  valueFrom:
                    fieldRef:
                      fieldPath: status.podIP
              envFrom:
                - secretRef:
                    name: silo-secrets
              ports:
                - { containerPort: 6379, name: gcs }
                - { containerPort: 8265, name: dashboard }
                - { containerPort: 10001, name: client }
                - { containerPort: 50051, name: weights }
                - { containerPort: 9100, name: learner-metrics }
                - { containerPort: 9101, name: replay-metrics }
              resources:
                requests: { cpu: "2", memory: 6Gi }
                limits: { cpu: "4", memory: 12Gi }
              volumeMounts:
                - { name: runs, mountPath: /runs }
                - { name: data, mountPath: /data, readOnly: true }
          volumes:
            - name: runs
              persistentVolumeClaim:
                claimName: silo-runs
            - name: data
              persistentVolumeClaim:
                claimName: silo-data
    workerGroupSpecs:
      - groupName: actors
        replicas: 4
        minReplicas: 1
        maxReplicas: 16
        rayStartParams:
          num-cpus: "2"
        template:
          spec:
            containers:
              - name: ray-worker
                image: silo:latest
                envFrom:
                  - secretRef:
                      name: silo-secrets
                ports:
                  - { containerPort: 9102, name: eval-metrics }
                  - { containerPort: 9110, name: actor-metrics }
                resources:
                  requests: { cpu: "2", memory: 4Gi }
                  limits: { cpu: "2", memory: 6Gi }
                volumeMounts:
                  - { name: data, mountPath: /data, readOnly: true }
            volumes:
              - name: data
                persistentVolumeClaim:
                  claimName: silo-data
