# The ops kit: adaspace, Prometheus scraping it (with the alert and recording rules in
# prometheus/rules/), and Grafana with the adaspace dashboard provisioned.
#
#   docker compose -f deploy/compose.yaml up --build
#
# gRPC on localhost:50051, Prometheus on http://localhost:9090, Grafana on
# http://localhost:3000 (anonymous viewer; admin/admin to edit). The checks in
# deploy/tests/ (run by scripts/test-all) parse every file here and test every metric
# the rules and the dashboard query against a live scrape of the server.
name: adaspace

services:
  adaspace:
    build:
      context: ..
      args:
        ADASPACE_GIT_SHA: ${ADASPACE_GIT_SHA:-unknown}
    image: adaspace:local
    ports:
      - "50051:50051"
    expose:
      - "9464"
    volumes:
      - adaspace-data:/data
    # The image's HEALTHCHECK (`adaspace health`) applies; SIGTERM drains and persists.
    stop_grace_period: 10s
    restart: unless-stopped

  prometheus:
    image: prom/prometheus:v2.53.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --storage.tsdb.retention.time=15d
    ports:
      - "9090:9090"
    volumes:
      - ./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - ./prometheus/rules:/etc/prometheus/rules:ro
      - prometheus-data:/prometheus
    depends_on:
      - adaspace
    restart: unless-stopped

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/adaspace.json
    ports:
      - "3000:3000"
    volumes:
      - ./grafana/provisioning:/etc/grafana/provisioning:ro
      - ./grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    depends_on:
      - prometheus
    restart: unless-stopped

volumes:
  adaspace-data:
  prometheus-data:
  grafana-data:
