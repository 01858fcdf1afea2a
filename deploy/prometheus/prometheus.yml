# Prometheus for the ops kit (compose.yaml): scrapes adaspace's /metrics every 15 s and
# loads the alert and recording rules. `promtool check config` passes on it (checked
# by deploy/tests when promtool is installed, as CI does).
global:
  scrape_interval: 15s
  evaluation_interval: 15s

rule_files:
  - rules/*.yml

scrape_configs:
  - job_name: adaspace
    static_configs:
      - targets: ["adaspace:9464"]
