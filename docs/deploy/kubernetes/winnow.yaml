# Winnow API replicas and workers on Kubernetes, against a PostgreSQL and an S3-compatible
# store you already run (a managed database and bucket, or operators in the cluster).
# The image is the repository's Dockerfile: docker build -t registry.example.com/winnow:0.1.0 .
# Secrets: kubectl create secret generic winnow \
#   --from-literal=WINNOW_DATABASE_URL=postgresql+psycopg://USER:PASS@HOST:5432/winnow \
#   --from-literal=AWS_ACCESS_KEY_ID=... --from-literal=AWS_SECRET_ACCESS_KEY=... \
#   --from-literal=WINNOW_BOOTSTRAP_ADMIN_KEY=...
apiVersion: v1
kind: ConfigMap
metadata:
  name: winnow
data:
  WINNOW_BLOB_URL: s3://winnow-episodes/prod
  AWS_ENDPOINT_URL: https://s3.example.com   # drop for AWS S3 itself
  AWS_REGION: us-east-1
  WINNOW_DB_POOL_SIZE: "5"
  WINNOW_DB_MAX_OVERFLOW: "5"
  WINNOW_LOG_LEVEL: info
---
apiVersion: batch/v1
kind: Job
metadata:
  name: winnow-migrate   # run once per release, before rolling the Deployments
spec:
  backoffLimit: 3
  template:
    spec:
      restartPolicy: OnFailure
      containers:
        - name: migrate
          image: registry.example.com/winnow:0.1.0
          command: ["winnow", "migrate"]
          envFrom: [{configMapRef: {name: winnow}}, {secretRef: {name: winnow}}]
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: winnow-api
spec:
  replicas: 3
  selector: {matchLabels: {app: winnow-api}}
  template:
    metadata:
      labels: {app: winnow-api}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "8000"}
    spec:
      terminationGracePeriodSeconds: 30
      containers:
        - name: api
          image: registry.example.com/winnow:0.1.0
          command: ["winnow", "serve", "--host", "0.0.0.0", "--workers", "0"]
          envFrom: [{configMapRef: {name: winnow}}, {secretRef: {name: winnow}}]
          ports: [{containerPort: 8000, name: http}]
          readinessProbe: {httpGet: {path: /health, port: http}, periodSeconds: 5}
          livenessProbe: {httpGet: {path: /health, port: http}, periodSeconds: 15, failureThreshold: 4}
          resources:
            requests: {cpu: "1", memory: 512Mi}   # an upload needs ~10 MiB, whatever its size
            limits: {memory: 1Gi}
          volumeMounts: [{name: scratch, mountPath: /data}]
      volumes: [{name: scratch, emptyDir: {}}]
---
apiVersion: v1
kind: Service
metadata:
  name: winnow-api
spec:
  selector: {app: winnow-api}
  ports: [{port: 80, targetPort: http}]
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: winnow-worker
spec:
  replicas: 8
  selector: {matchLabels: {app: winnow-worker}}
  template:
    metadata:
      labels: {app: winnow-worker}
      annotations: {prometheus.io/scrape: "true", prometheus.io/port: "9100"}
    spec:
      terminationGracePeriodSeconds: 120   # SIGTERM: the current job finishes first
      containers:
        - name: worker
          image: registry.example.com/winnow:0.1.0
          command: ["winnow", "worker", "--metrics-port", "9100", "--metrics-host", "0.0.0.0"]
          envFrom: [{configMapRef: {name: winnow}}, {secretRef: {name: winnow}}]
          ports: [{containerPort: 9100, name: metrics}]
          livenessProbe: {httpGet: {path: /health, port: metrics}, periodSeconds: 30}
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {memory: 2Gi}   # decoded episode + WINNOW_MAX_CHUNK_BYTES of chunk buffer
          volumeMounts: [{name: scratch, mountPath: /data}]   # downloaded blobs while scoring
      volumes: [{name: scratch, emptyDir: {}}]
