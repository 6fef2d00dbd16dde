# One machine: PostgreSQL, a router and the coordinator.
#   docker compose -f deploy/docker-compose.yml up --build
# With two more ingest workers (the override in compose/):
#   docker compose -f deploy/docker-compose.yml -f deploy/compose/ingest-workers.compose.yml up --build
# Robots connect to tcp/<this host>:7447 (use TLS credentials for anything beyond a lab network).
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

  router:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["router", "up", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]

  migrate:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["db", "upgrade", "--db", "postgresql+psycopg://fleet:fleet@db/fleet"]
    depends_on: { db: { condition: service_healthy } }

  coordinator:
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["coordinator", "up", "--db", "postgresql+psycopg://fleet:fleet@db/fleet", "--data-dir", "/srv/fleet",
              "--connect", "tcp/router:7447", "--schedule"]
    volumes: [fleetdata:/srv/fleet]
    depends_on: { migrate: { condition: service_completed_successfully }, router: { condition: service_started } }
    stop_signal: SIGTERM

volumes:
  pgdata:
  fleetdata:
