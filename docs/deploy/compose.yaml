# Winnow on PostgreSQL + S3-compatible storage, with API replicas and workers as separate
# services. Example only: set real secrets, and put a load balancer in front of `api`.
#   docker build -t winnow .   (from the repository root)
#   docker compose -f docs/deploy/compose.yaml up --scale api=2 --scale worker=4
x-winnow-env: &winnow-env
  WINNOW_DATABASE_URL: postgresql+psycopg://winnow:winnow@postgres:5432/winnow
  WINNOW_BLOB_URL: s3://winnow/episodes
  AWS_ENDPOINT_URL: http://s3:8333
  AWS_ACCESS_KEY_ID: winnow
  AWS_SECRET_ACCESS_KEY: change-me-secret
  AWS_REGION: us-east-1
  WINNOW_DB_POOL_SIZE: "5"
  WINNOW_DB_MAX_OVERFLOW: "5"

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: winnow
      POSTGRES_PASSWORD: winnow
      POSTGRES_DB: winnow
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "winnow"]
      interval: 5s

  s3:
    image: chrislusf/seaweedfs
    command: server -s3 -s3.config=/etc/seaweedfs/s3.json -dir=/data
    volumes:
      - s3data:/data
      - ./s3.json:/etc/seaweedfs/s3.json:ro

  make-bucket:
    image: amazon/aws-cli
    environment: *winnow-env
    entrypoint: ["sh", "-c", "until aws --endpoint-url $$AWS_ENDPOINT_URL s3 mb s3://winnow || aws --endpoint-url $$AWS_ENDPOINT_URL s3 ls s3://winnow; do sleep 2; done"]
    depends_on: [s3]

  migrate:
    image: winnow
    environment: *winnow-env
    command: ["winnow", "migrate"]
    depends_on:
      postgres: {condition: service_healthy}

  api:
    image: winnow
    environment:
      <<: *winnow-env
      WINNOW_WORKERS: "0"            # workers run as their own service below
      WINNOW_BOOTSTRAP_ADMIN_KEY: change-me-admin-key-0123456789
    command: ["winnow", "serve", "--host", "0.0.0.0", "--workers", "0"]
    ports: ["8000-8001:8000"]
    depends_on:
      migrate: {condition: service_completed_successfully}
      make-bucket: {condition: service_completed_successfully}

  worker:
    image: winnow
    environment: *winnow-env
    command: ["winnow", "worker", "--metrics-port", "9100", "--metrics-host", "0.0.0.0"]
    stop_grace_period: 60s           # SIGTERM lets the current job finish
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:9100/health')"]
      interval: 15s
    depends_on:
      migrate: {condition: service_completed_successfully}

volumes:
  pgdata: {}
  s3data: {}
