# Prometheus for one fleet: the coordinator(s), optionally the agents, and the fleet's alert rules.
#   prometheus --config.file=deploy/prometheus/prometheus.yml --storage.tsdb.path=/var/lib/prometheus/fleet
# Checked by `promtool check config` in tests/coordinator/test_alerts.py. See docs/operations.md.
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - fleet-alert-rules.yml   # `fleet coordinator alert-rules` writes it

scrape_configs:
  # Every coordinator process (`--metrics-listen`; 127.0.0.1:9464 by default). Each exports its
  # own counters; the one holding the control lease also exports the fleet's figures.
  - job_name: fleet-coordinator
    static_configs:
      - targets: ["127.0.0.1:9464"]
  # Agents started with `fleet agent --metrics-listen HOST:PORT` (off by default): add each robot.
  - job_name: fleet-agent
    static_configs:
      - targets: []
