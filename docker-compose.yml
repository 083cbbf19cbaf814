# PostgreSQL, a one-shot migration, the API, a Dask scheduler, scalable Dask workers and the job
# runner.  Start (both secrets are required; the password goes into a URL, so keep it URL-safe):
#   POSTGRES_PASSWORD=$(openssl rand -hex 24) BFD_ADMIN_API_KEY=$(openssl rand -hex 24) docker compose up -d
# Scale:            docker compose up -d --scale dask-worker=4
# The Dask scheduler and workers run whatever code is submitted to them, so they get neither the
# database URL nor the admin key, and the Dask dashboard is reachable from this host only.
x-bfd: &bfd
  build: .
  image: bfd:latest

# only for the services that need the database and the key: migrate, api, runner
x-bfd-env: &bfd-env
  BFD_ENV: production
  BFD_DATABASE_URL: postgresql+psycopg://bfd:${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}@db:5432/bfd
  BFD_ADMIN_API_KEY: ${BFD_ADMIN_API_KEY:?set BFD_ADMIN_API_KEY to a secret of 16+ characters}

services:
  db:
    image: postgres:16
    environment:
      POSTGRES_USER: bfd
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD}
      POSTGRES_DB: bfd
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "bfd", "-d", "bfd"]
      interval: 2s
      timeout: 3s
      retries: 30

  migrate:
    <<: *bfd
    command: ["bfd", "db", "upgrade"]
    environment: *bfd-env
    restart: "no"
    depends_on:
      db:
        condition: service_healthy

  api:
    <<: *bfd
    command: ["bfd", "serve", "--workers", "2"]
    environment:
      <<: *bfd-env
      # the host's block files, shared by the API's processes; rebuilt from the database if lost,
      # so in memory (tmpfs: a block is written at every cold read, 5x faster than to a disk)
      BFD_CACHE_DIR: /var/cache/bfd/blocks
      BFD_CACHE_BYTES: "2147483648"
    volumes:
      - type: tmpfs
        target: /var/cache/bfd
        tmpfs:
          size: 2415919104  # BFD_CACHE_BYTES and room for the files being written
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/healthz')"]
      interval: 10s

  scheduler:
    <<: *bfd
    command: ["dask", "scheduler", "--port", "8786", "--dashboard-address", ":8787"]
    ports:
      - "127.0.0.1:8787:8787"

  dask-worker:
    <<: *bfd
    command: ["dask", "worker", "tcp://scheduler:8786", "--nthreads", "1", "--nworkers", "1"]
    environment:
      # keep freed memory (Dask's default trims it at once: 1.6x slower blocks; workers/runner.py)
      DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__MALLOC_TRIM_THRESHOLD_: "2147483648"
      DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON__MALLOC_MMAP_THRESHOLD_: "2147483648"
    depends_on:
      - scheduler

  runner:
    <<: *bfd
    command: ["bfd", "worker"]
    environment:
      <<: *bfd-env
      BFD_DASK_SCHEDULER: tcp://scheduler:8786
    restart: unless-stopped
    depends_on:
      migrate:
        condition: service_completed_successfully
      scheduler:
        condition: service_started

volumes:
  pgdata:
