# objmap on PostgreSQL: a one-shot migration, the API (no in-process worker) and workers.
#
#   docker compose -f docker/compose.yaml up --build --scale worker=3
#
# Settings come from the environment (or an .env file next to this one):
#   OBJMAP_ADMIN_TOKEN   the administrator token; unset, the API generates one, keeps it in
#                        its data volume and prints it at start-up
#   OBJMAP_DB_PASSWORD   the PostgreSQL password (default "objmap": change it outside a
#                        trial)
#   OBJMAP_PORT          the published API port (default 8000)
#   OBJMAP_PUBLIC_URL    the API's address as webhook receivers and Home Assistant see it
#   OBJMAP_MQTT_URL      e.g. mqtt://192.168.1.10:1883 to publish events and HA discovery

name: objmap

x-objmap: &objmap
  image: objmap:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  environment: &objmap-env
    OBJMAP_DATABASE_URL: postgresql+psycopg://objmap:${OBJMAP_DB_PASSWORD:-objmap}@postgres:5432/objmap
    OBJMAP_DATA_DIR: /data
    OBJMAP_ADMIN_TOKEN: ${OBJMAP_ADMIN_TOKEN:-}
    # notifications: links in events, the broker, webhook targets the SSRF guard allows,
    # and the key encrypting webhook secrets (unset: generated into the shared data volume)
    OBJMAP_PUBLIC_URL: ${OBJMAP_PUBLIC_URL:-http://localhost:8000}
    OBJMAP_MQTT_URL: ${OBJMAP_MQTT_URL:-}
    OBJMAP_WEBHOOK_ALLOW: ${OBJMAP_WEBHOOK_ALLOW:-}
    OBJMAP_SECRET_KEY: ${OBJMAP_SECRET_KEY:-}
  volumes:
    - objmap-data:/data

services:
  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: objmap
      POSTGRES_PASSWORD: ${OBJMAP_DB_PASSWORD:-objmap}
      POSTGRES_DB: objmap
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U objmap -d objmap"]
      interval: 5s
      timeout: 5s
      retries: 12
      start_period: 10s
    restart: unless-stopped

  # upgrades the schema once, before anything else touches the database
  migrate:
    <<: *objmap
    command: ["objmap", "migrate"]
    depends_on:
      postgres:
        condition: service_healthy
    restart: "no"

  api:
    <<: *objmap
    # processing is left to the worker service below
    command: ["objmap", "serve", "--host", "0.0.0.0", "--port", "8000", "--no-worker"]
    environment:
      <<: *objmap-env
      OBJMAP_IN_PROCESS_WORKER: "false"
    ports:
      - "${OBJMAP_PORT:-8000}:8000"
    healthcheck:
      test: ["CMD", "python", "-c",
             "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=3)"]
      interval: 10s
      timeout: 5s
      retries: 6
      start_period: 20s
    depends_on:
      postgres:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

  # as many as you like: `--scale worker=N`; one site is processed by one worker at a time
  worker:
    <<: *objmap
    command: ["objmap", "worker"]
    depends_on:
      postgres:
        condition: service_healthy
      migrate:
        condition: service_completed_successfully
    restart: unless-stopped

volumes:
  postgres-data:
  objmap-data:
