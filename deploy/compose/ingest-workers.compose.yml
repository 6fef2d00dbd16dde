# Override for deploy/docker-compose.yml: the coordinator becomes ingest shard 0 of 3, and two
# workers serve shards 1 and 2 (same database, same blob volume).
#   docker compose -f deploy/docker-compose.yml -f deploy/compose/ingest-workers.compose.yml up --build
services:
  coordinator:
    command: ["coordinator", "up", "--db", "postgresql+psycopg://fleet:fleet@db/fleet", "--data-dir", "/srv/fleet",
              "--connect", "tls/router:7447", "--credentials", "/srv/fleet/credentials", "--schedule", "--shard", "0/3"]

  ingest-1:
    build: { context: .., dockerfile: deploy/Dockerfile }  # paths resolve from deploy/, the first file
    command: ["coordinator", "up", "--roles", "ingest", "--db", "postgresql+psycopg://fleet:fleet@db/fleet", "--data-dir", "/srv/fleet",
              "--connect", "tls/router:7447", "--credentials", "/srv/fleet/credentials", "--shard", "1/3"]
    volumes: [fleetdata:/srv/fleet]
    depends_on: { migrate: { condition: service_completed_successfully }, router: { condition: service_started } }
    stop_signal: SIGTERM

  ingest-2:
    build: { context: .., dockerfile: deploy/Dockerfile }  # paths resolve from deploy/, the first file
    command: ["coordinator", "up", "--roles", "ingest", "--db", "postgresql+psycopg://fleet:fleet@db/fleet", "--data-dir", "/srv/fleet",
              "--connect", "tls/router:7447", "--credentials", "/srv/fleet/credentials", "--shard", "2/3"]
    volumes: [fleetdata:/srv/fleet]
    depends_on: { migrate: { condition: service_completed_successfully }, router: { condition: service_started } }
    stop_signal: SIGTERM
