# A plant: the API, the 3D viewer (its own process, reached only through the API's /viser/
# proxy), two workers, PostgreSQL, Redis, and the migrations run once before they start.
#   MULTICAL_SECRET_KEY=$(openssl rand -hex 32) docker compose -f docker/compose.yaml up -d
#   docker compose -f docker/compose.yaml exec api multical admin create-user boss --role admin
# The same topology runs without Docker as processes on one machine (docs/operations.md,
# "A plant"); tests/docker/test_compose.py starts this file's commands and environment that
# way against the local PostgreSQL and Redis.
name: multical

x-multical: &multical
  image: multical:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  environment: &multical-environment
    MULTICAL_ENVIRONMENT: production
    MULTICAL_SECRET_KEY: ${MULTICAL_SECRET_KEY:?set MULTICAL_SECRET_KEY to a secret of 16 or more characters}
    MULTICAL_DATABASE_URL: postgresql+psycopg://multical:${POSTGRES_PASSWORD:-multical}@postgres:5432/multical
    MULTICAL_QUEUE_URL: redis://redis:6379/0
    MULTICAL_WORKER: external
    MULTICAL_WORKER_THREADS: "2"

services:
  postgres:
    image: postgres:16-bookworm
    restart: unless-stopped
    environment:
      POSTGRES_USER: multical
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-multical}
      POSTGRES_DB: multical
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "multical", "-d", "multical"]
      interval: 5s
      timeout: 3s
      retries: 20

  redis:
    image: redis:7-bookworm
    restart: unless-stopped
    # queued tasks survive a Redis restart; anything lost is re-enqueued by system.recover
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redis-data:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20

  migrate:
    <<: *multical
    restart: "no"
    command: ["multical", "admin", "migrate"]
    healthcheck:
      disable: true
    depends_on:
      postgres:
        condition: service_healthy

  # --workers N: N uvicorn processes behind the one port, stateless (login limit and gateway
  # token revocations shared through Redis); how many cells a process takes: docs/operations.md,
  # "Sizing a plant". Keep N x 3 x MULTICAL_DB_POOL_SIZE plus the workers' connections under
  # PostgreSQL's max_connections (100).
  api:
    <<: *multical
    command: ["multical", "serve", "--no-migrate", "--host", "0.0.0.0", "--port", "8000", "--workers", "2"]
    ports:
      - "${MULTICAL_PUBLISH:-8000}:8000"
    environment:
      <<: *multical-environment
      MULTICAL_DB_POOL_SIZE: "8"
      # the viewer service below; its key is derived from MULTICAL_SECRET_KEY on both sides
      MULTICAL_VIEWER_URL: http://viewer:8010
    volumes:
      - api-data:/var/lib/multical
    healthcheck:
      test: ["CMD", "python", "-m", "app.system.healthcheck", "api"]
      interval: 15s
      timeout: 5s
      start_period: 40s
      retries: 3
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy

  # one viewer for every API replica (viser keeps each browser's view in this process);
  # not published: it answers only requests with the API proxy's key
  viewer:
    <<: *multical
    command: ["multical", "viewer", "--host", "0.0.0.0"]
    environment:
      <<: *multical-environment
      MULTICAL_VIEWER_PORT: "8010"
    expose:
      - "8010"
    healthcheck:
      test: ["CMD", "python", "-m", "app.viewer.healthcheck"]
      interval: 15s
      timeout: 5s
      start_period: 40s
      retries: 3
    depends_on:
      migrate:
        condition: service_completed_successfully

  worker:
    <<: *multical
    command: ["multical", "worker", "--threads", "2"]
    deploy:
      replicas: 2
    healthcheck:
      test: ["CMD", "python", "-m", "app.system.healthcheck", "worker"]
      interval: 30s
      timeout: 10s
      start_period: 20s
      retries: 3
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy

volumes:
  postgres-data:
  redis-data:
  api-data:
