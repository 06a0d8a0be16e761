# Prometheus for a distributed SILO run (docker-compose.yml; docs/distributed.md).
#
# Every SILO process registers its metrics endpoint in Redis (`silo:ctl:endpoints`); the driver
# (`services.train --prometheus-sd FILE`) keeps FILE in Prometheus' file_sd format, labelled
# role=learner | replay | evaluator | actor-<i>. In compose FILE is /runs/prometheus/silo.json
# on the shared `runs` volume, mounted read-only here; Prometheus re-reads it when it changes.
# Outside compose, point `files:` at <run>/prometheus_targets.json.
global:
  scrape_interval: 5s
  scrape_timeout: 4s
  evaluation_interval: 15s

scrape_configs:
  - job_name: silo
    file_sd_configs:
      - files:
          - /runs/prometheus/*.json
        refresh_interval: 30s
    relabel_configs:
      - source_labels: [role]
        regex: "actor-.*"
        target_label: component
        replacement: actor
      - source_labels: [role]
        regex: "(learner|replay|evaluator)"
        target_label: component
        replacement: "$1"

  - job_name: prometheus
    static_configs:
      - targets: ["localhost:9090"]
