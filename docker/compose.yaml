# crossgen with the redis queue backend: one API, two workers, redis.
#   docker compose -f docker/compose.yaml up --build
# Uploads and artifacts live in Redis (TTL, size cap); set CROSSGEN_ARTIFACT_STORE=path and
# mount one shared volume at /data in api and workers to keep them on disk instead.
x-crossgen: &crossgen
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: crossgen:latest
  restart: unless-stopped
  environment:
    CROSSGEN_QUEUE: redis
    CROSSGEN_REDIS_URL: redis://redis:6379/0
    CROSSGEN_ARTIFACT_STORE: redis
    CROSSGEN_API_KEYS: ${CROSSGEN_API_KEYS:-}
    CROSSGEN_CORS_ORIGINS: ${CROSSGEN_CORS_ORIGINS:-}
  depends_on:
    redis:
      condition: service_healthy

services:
  redis:
    image: redis:7-alpine
    command: ["redis-server", "--appendonly", "yes"]
    volumes: ["redis-data:/data"]
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      retries: 10

  api:
    <<: *crossgen
    ports: ["8000:8000"]
    command: ["crossgen", "serve", "--workers", "0"]

  worker-1:
    <<: *crossgen
    command: ["crossgen", "worker", "--name", "worker-1"]
    healthcheck:
      disable: true

  worker-2:
    <<: *crossgen
    command: ["crossgen", "worker", "--name", "worker-2"]
    healthcheck:
      disable: true

volumes:
  redis-data:
