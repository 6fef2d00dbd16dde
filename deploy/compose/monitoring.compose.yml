# Override for deploy/docker-compose.yml: Prometheus with the fleet's alert rules, scraping the
# coordinator. It shares the coordinator's network namespace, so deploy/prometheus/prometheus.yml's
# 127.0.0.1:9464 is the coordinator's loopback listener (nothing else can reach it).
#   docker compose -f deploy/docker-compose.yml -f deploy/compose/monitoring.compose.yml up --build
# Prometheus' UI on the host's 127.0.0.1:9090; import deploy/grafana/fleet-dashboard.json in Grafana.
services:
  coordinator:
    ports: ["127.0.0.1:9090:9090"]

  prometheus:
    image: prom/prometheus:v2.53.0
    network_mode: "service:coordinator"
    command: ["--config.file=/etc/prometheus/prometheus.yml", "--storage.tsdb.path=/prometheus",
              "--web.listen-address=0.0.0.0:9090"]
    volumes:
      - ./prometheus:/etc/prometheus:ro   # paths resolve from deploy/, the first file
      - prometheusdata:/prometheus
    depends_on: { coordinator: { condition: service_started } }

volumes:
  prometheusdata:
