# Placeit on one machine with Docker Compose: PostgreSQL catalogue, a Ray cluster
# (head + workers), the REST API and the worker daemon, sharing one data volume.
#
#   export RAY_AUTH_TOKEN=$(openssl rand -hex 32)   # Ray token authentication
#   docker compose -f deploy/compose.yaml up --build --scale ray-worker=2
#   docker compose -f deploy/compose.yaml run --rm worker submit /config/job.yaml
#
# Ports are published on 127.0.0.1 only. `placeit serve` (the REST API) arrives with
# the API issue; until then the `api` service exits with "No such command".

name: placeit

x-placeit: &placeit
  image: placeit:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile
  environment:
    PLACEIT_DATA_DIR: /data
    PLACEIT_DATABASE_URL: postgresql+psycopg://placeit:placeit@postgres:5432/placeit
    RAY_ADDRESS: ray-head:6379
    RAY_AUTH_MODE: token
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN, e.g. to the output of openssl rand -hex 32}
  volumes:
    - placeit-data:/data
    - ./config:/config:ro
  restart: unless-stopped

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: placeit
      POSTGRES_PASSWORD: placeit
      POSTGRES_DB: placeit
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U placeit -d placeit"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  ray-head:
    <<: *placeit
    entrypoint: ["ray"]
    # No CPUs on the head: evaluator actors run on the ray-worker nodes.
    command: ["start", "--head", "--port=6379", "--num-cpus=0", "--dashboard-host=0.0.0.0",
              "--block"]
    ports:
      - "127.0.0.1:8265:8265"
    shm_size: 2gb

  ray-worker:
    <<: *placeit
    entrypoint: ["ray"]
    command: ["start", "--address=ray-head:6379", "--block"]
    depends_on: [ray-head]
    shm_size: 2gb

  api:
    <<: *placeit
    command: ["serve", "--host", "0.0.0.0", "--port", "8000"]
    ports:
      - "127.0.0.1:8000:8000"
    depends_on:
      postgres:
        condition: service_healthy

  worker:
    <<: *placeit
    command: ["worker", "--executor", "ray"]
    depends_on:
      postgres:
        condition: service_healthy
      ray-head:
        condition: service_started
    stop_grace_period: 2m   # SIGTERM: the running job is checkpointed and requeued

volumes:
  placeit-data:
  postgres-data:
