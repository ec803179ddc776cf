# A long-running Ray cluster on Kubernetes with the KubeRay operator (ray.io/v1), plus
# the placeit worker daemon as a Deployment that drives jobs on it.
#
#   kubectl create secret generic placeit-db \
#       --from-literal=url=postgresql+psycopg://placeit:…@postgres:5432/placeit
#   kubectl apply -f deploy/kuberay-raycluster.yaml
#
# KubeRay sets the Ray containers' command to `ray start …` (overriding the image's
# `placeit` ENTRYPOINT); the worker Deployment uses the ENTRYPOINT with its args.
#
# The data volume must be ReadWriteMany (NFS, CephFS, EFS, …): the worker daemon, the
# API and (with --executor ray-task) the Ray workers all read and write datasets there.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: placeit-data
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 100Gi
---
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: placeit
spec:
  rayVersion: "2.60.0"   # the Ray version installed in the image (ray --version)
  enableInTreeAutoscaling: true
  headGroupSpec:
    rayStartParams:
      dashboard-host: "0.0.0.0"
      num-cpus: "0"          # evaluator actors run on the workers
    template:
      spec:
        securityContext:
          runAsUser: 1000
          runAsNonRoot: true
          fsGroup: 1000
        containers:
          - name: ray-head
            image: placeit:latest
            env: &placeit-env
              - name: PLACEIT_DATA_DIR
                value: /data
              - name: PLACEIT_DATABASE_URL
                valueFrom:
                  secretKeyRef: {name: placeit-db, key: url}
            ports:
              - {containerPort: 6379, name: gcs}
              - {containerPort: 8265, name: dashboard}
            resources:
              requests: {cpu: "1", memory: 4Gi}
              limits: {cpu: "2", memory: 4Gi}
            volumeMounts: &placeit-mounts
              - {name: data, mountPath: /data}
        volumes: &placeit-volumes
          - name: data
            persistentVolumeClaim: {claimName: placeit-data}
  workerGroupSpecs:
    - groupName: evaluators
      replicas: 2
      minReplicas: 1
      maxReplicas: 16
      rayStartParams: {}
      template:
        spec:
          securityContext:
            runAsUser: 1000
            runAsNonRoot: true
            fsGroup: 1000
          containers:
            - name: ray-worker
              image: placeit:latest
              env: *placeit-env
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
              volumeMounts: *placeit-mounts
          volumes: *placeit-volumes
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: placeit-worker
spec:
  replicas: 1
  selector:
    matchLabels: {app: placeit-worker}
  template:
    metadata:
      labels: {app: placeit-worker}
    spec:
      terminationGracePeriodSeconds: 120   # SIGTERM: checkpoint and requeue the job
      securityContext:
        runAsUser: 1000
        runAsNonRoot: true
        fsGroup: 1000
      containers:
        - name: worker
          image: placeit:latest
          args: ["worker", "--executor", "ray"]
          env:
            - name: PLACEIT_DATA_DIR
              value: /data
            - name: PLACEIT_DATABASE_URL
              valueFrom:
                secretKeyRef: {name: placeit-db, key: url}
            - name: RAY_ADDRESS
              value: placeit-head-svc:6379
          resources:
            requests: {cpu: "1", memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: placeit-data}
