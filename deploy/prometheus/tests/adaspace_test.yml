# Unit tests of the alert rules: `promtool test rules deploy/prometheus/tests/*.yml`
# (deploy/tests runs it). Each alert fires on the series that should trigger it and
# stays silent on the quiet ones beside them.
rule_files:
  - ../rules/adaspace.yml
evaluation_interval: 1m

tests:
  - interval: 1m
    input_series:
      - series: 'up{job="adaspace", instance="a:9464"}'
        values: "1 1 0 0 0 0"
      - series: 'adaspace_persist_failures_total{job="adaspace", instance="a:9464"}'
        values: "0 0 0 1 1 1"
      - series: 'adaspace_refused_swaps_total{job="adaspace", instance="a:9464"}'
        values: "0x5"
    alert_rule_test:
      - eval_time: 5m
        alertname: AdaspaceDown
        exp_alerts:
          - exp_labels: {severity: critical, job: adaspace, instance: "a:9464"}
            exp_annotations:
              summary: "adaspace a:9464 is not answering scrapes"
              description: "Prometheus cannot scrape /metrics; the server is down or unreachable."
      - eval_time: 5m
        alertname: AdaspacePersistFailures
        exp_alerts:
          - exp_labels: {severity: critical, job: adaspace, instance: "a:9464"}
            exp_annotations:
              summary: "adaspace failed to write session snapshots"
              description: "Adapted sets are not swapped in while their snapshot cannot be written (disk full or read-only data directory?)."
      - eval_time: 5m
        alertname: AdaspaceRefusedSwaps
        exp_alerts: []

  - interval: 1m
    # 10% of calls end INTERNAL for 10 minutes; a client's NOT_FOUNDs do not count.
    input_series:
      - series: 'adaspace_grpc_requests_total{method="GetStats", code="OK"}'
        values: "0+90x20"
      - series: 'adaspace_grpc_requests_total{method="GetStats", code="INTERNAL"}'
        values: "0+10x20"
      - series: 'adaspace_grpc_requests_total{method="GetSession", code="NOT_FOUND"}'
        values: "0+500x20"
      - series: 'adaspace_refused_swaps_total'
        values: "0 0 0 2 2 2 2 2 2 2 2 2 2 2 2 2 2 2 2 2 2"
    alert_rule_test:
      - eval_time: 15m
        alertname: AdaspaceServerErrors
        exp_alerts: []
      - eval_time: 15m
        alertname: AdaspaceRefusedSwaps
        exp_alerts:
          - exp_labels: {severity: warning}
            exp_annotations:
              summary: "adaspace refused 2 adapted action sets in the last hour"
              description: "An adaptation produced a set worse than the serving one on the same samples; the serving set was kept. The driver should never do this: look at the adaptation logs."

  - interval: 1m
    input_series:
      - series: 'adaspace_grpc_requests_total{method="GetStats", code="OK"}'
        values: "0+90x20"
      - series: 'adaspace_grpc_requests_total{method="GetStats", code="INTERNAL"}'
        values: "0+10x20"
    alert_rule_test:
      - eval_time: 15m
        alertname: AdaspaceServerErrors
        exp_alerts:
          - exp_labels: {severity: critical}
            exp_annotations:
              summary: "adaspace: 10% of gRPC calls fail server-side"
              description: "UNKNOWN/INTERNAL/UNAVAILABLE/DATA_LOSS/DEADLINE_EXCEEDED over 5% of calls for 5 minutes (dashboard: Errors by code)."
