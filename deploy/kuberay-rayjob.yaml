# A batch experiment as a KubeRay RayJob: KubeRay creates a Ray cluster, submits
# `placeit batch /config/exp.yaml` to it (the Jobs API, as `ray job submit` does),
# and deletes the cluster when the job ends. Jobs and datasets are recorded in the
# catalogue (PLACEIT_DATABASE_URL) and the shared data volume. It uses the
# `placeit-data` PVC and the `placeit-db` secret of kuberay-raycluster.yaml.
#
#   kubectl apply -f deploy/kuberay-rayjob.yaml
#   kubectl logs -f job/placeit-batch      # the batch's JSON summary is the last line
apiVersion: v1
kind: ConfigMap
metadata:
  name: placeit-experiment
data:
  exp.yaml: |
    name: tabletop-sweep
    scenarios: [mug-on-table, banana-on-table]
    methods: [cma_mae, contact_me_rand]
    seeds: [0, 1]
    budgets: [20000]
    dr: {trials: 10}
---
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: placeit-batch
spec:
  entrypoint: placeit batch /config/exp.yaml
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    env_vars:
      PLACEIT_DATA_DIR: /data
  rayClusterSpec:
    rayVersion: "2.60.0"   # the Ray version installed in the image (ray --version)
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
        num-cpus: "0"
      template:
        spec:
          securityContext: {runAsUser: 1000, runAsNonRoot: true, fsGroup: 1000}
          containers:
            - name: ray-head
              image: placeit:latest
              env: &env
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
              volumeMounts: &mounts
                - {name: data, mountPath: /data}
                - {name: config, mountPath: /config, readOnly: true}
          volumes: &volumes
            - name: data
              persistentVolumeClaim: {claimName: placeit-data}
            - name: config
              configMap: {name: placeit-experiment}
    workerGroupSpecs:
      - groupName: evaluators
        replicas: 4
        minReplicas: 1
        maxReplicas: 16
        rayStartParams: {}
        template:
          spec:
            securityContext: {runAsUser: 1000, runAsNonRoot: true, fsGroup: 1000}
            containers:
              - name: ray-worker
                image: placeit:latest
                env: *env
                resources:
                  requests: {cpu: "4", memory: 8Gi}
                  limits: {cpu: "4", memory: 8Gi}
                volumeMounts: *mounts
            volumes: *volumes
