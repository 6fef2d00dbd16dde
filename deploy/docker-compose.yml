# One machine: PostgreSQL, the central router and the coordinator, with TLS and access control.
#   FLEET_HOST=fleet.example.org docker compose -f deploy/docker-compose.yml up --build
# With two more ingest workers (the override in compose/):
#   docker compose -f deploy/docker-compose.yml -f deploy/compose/ingest-workers.compose.yml up --build
# The first start creates the fleet's CA in the fleetdata volume (FLEET_HOST: the name robots
# reach this machine at). Robots connect to tls/$FLEET_HOST:7447 with a bundle from
#   docker compose -f deploy/docker-compose.yml run --rm coordinator credentials robot r1 --data-dir /srv/fleet \
#       --db postgresql+psycopg://fleet:fleet@db/fleet
# and are admitted once registered (the router reads the registry when it starts: restart it).
# Only TLS with access control is published; nothing listens in plain TCP.
services:
  db:
    image: postgres:15
    environment:
      POSTGRES_USER: fleet
      POSTGRES_PASSWORD: fleet
      POSTGRES_DB: fleet
    volumes: [pgdata:/var/lib/postgresql/data]
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "fleet"]
      interval: 2s
      retries: 30

  migrate:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["db", "upgrade", "--db", "postgresql+psycopg://fleet:fleet@db/fleet"]
    depends_on: { db: { condition: service_healthy } }

  credentials:
    build: { context: .., dockerfile: deploy/Dockerfile }
    entrypoint: ["sh", "-c"]
    # Once: the CA, the certificate of this machine's router (its names: the compose service and
    # FLEET_HOST) and the model-signing key. They stay in the volume, on this machine only.
    command: ["test -f /srv/fleet/credentials/ca.pem || fleet credentials init --dir /srv/fleet/credentials --host router --host ${FLEET_HOST:-localhost}"]
    volumes: [fleetdata:/srv/fleet]

  router:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["router", "up", "--listen", "tls/0.0.0.0:7447", "--credentials", "/srv/fleet/credentials", "--db", "postgresql+psycopg://fleet:fleet@db/fleet"]
    ports: ["7447:7447"]
    volumes: [fleetdata:/srv/fleet]
    depends_on: { migrate: { condition: service_completed_successfully }, credentials: { condition: service_completed_successfully } }

  coordinator:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["coordinator", "up", "--db", "postgresql+psycopg://fleet:fleet@db/fleet", "--data-dir", "/srv/fleet",
              "--connect", "tls/router:7447", "--credentials", "/srv/fleet/credentials", "--schedule",
              "--metrics-listen", "127.0.0.1:9464"]
    volumes: [fleetdata:/srv/fleet]
    depends_on: { migrate: { condition: service_completed_successfully }, router: { condition: service_started } }
    stop_signal: SIGTERM
    # /readyz inside the container: workers alive, store writable, router reachable.
    healthcheck:
      test: ["CMD", "fleet", "coordinator", "ready", "--url", "http://127.0.0.1:9464"]
      interval: 10s
      timeout: 10s
      start_period: 60s
      retries: 3

volumes:
  pgdata:
  fleetdata:
