# The distributed deployment: `docker compose up --scale worker=4`.
# PostgreSQL holds the plans (the source of truth), Redis is the Celery broker, `migrate` applies
# the schema once before the API and the workers start; every worker takes plans from one queue.
x-service-env: &service-env
  DATABASE_URL: postgresql://spiral:spiral@postgres:5432/spiral
  BROKER_URL: redis://redis:6379/0
  PLAN_QUEUE: plans
  MAX_UPLOAD_BYTES: "67108864"
  MAX_TRIANGLES: "1000000"
  PLAN_SOFT_TIME_LIMIT_S: "600"
  PLAN_HARD_TIME_LIMIT_S: "660"
  API_KEYS: ${API_KEYS:-}

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: spiral
      POSTGRES_PASSWORD: spiral
      POSTGRES_DB: spiral
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "spiral", "-d", "spiral"]
      interval: 2s
      retries: 30

  redis:
    image: redis:7
    # append-only: queued plans survive a Redis restart
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 2s
      retries: 30

  migrate:
    build: .
    command: ["spiral-inspect", "migrate"]
    environment: *service-env
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    build: .
    command: ["spiral-inspect", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment: *service-env
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/ready', timeout=3)"]
      interval: 5s
      retries: 10
    restart: unless-stopped

  worker:
    build: .
    command: ["spiral-inspect", "worker"]
    environment: *service-env
    depends_on:
      migrate:
        condition: service_completed_successfully
      redis:
        condition: service_healthy
    # SIGTERM lets a worker finish or hand back its plan (acks_late) before it is killed
    stop_grace_period: 60s
    restart: unless-stopped

volumes:
  pgdata:
  redisdata:
