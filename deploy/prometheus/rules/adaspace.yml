# adaspace: recording rules (the dashboard's and the alerts' building blocks) and alerts.
# Every metric named here exists in a live scrape of the server: deploy/tests checks it
# (and `promtool check rules` when promtool is installed, as CI does).
#
# "Server errors" are the codes that say the server failed a well-formed call:
# UNKNOWN, INTERNAL, UNAVAILABLE (draining, so also expected around restarts), DATA_LOSS,
# DEADLINE_EXCEEDED. Client mistakes (INVALID_ARGUMENT, NOT_FOUND, ALREADY_EXISTS,
# FAILED_PRECONDITION, UNAUTHENTICATED) and CANCELLED (a client closing its stream) are
# not; RESOURCE_EXHAUSTED (sessions limit, memory budget) has its own alert.
groups:
  - name: adaspace.recording
    rules:
      - record: adaspace:grpc_requests:rate5m
        expr: sum by (service, method, code) (rate(adaspace_grpc_requests_total[5m]))
      - record: adaspace:grpc_server_errors:ratio_rate5m
        expr: |
          sum(rate(adaspace_grpc_requests_total{code=~"UNKNOWN|INTERNAL|UNAVAILABLE|DATA_LOSS|DEADLINE_EXCEEDED"}[5m]))
            /
          clamp_min(sum(rate(adaspace_grpc_requests_total[5m])), 1e-9)
      - record: adaspace:nearest_request_errors:ratio_rate5m
        expr: |
          sum(rate(adaspace_requests_total{outcome="error"}[5m]))
            /
          clamp_min(sum(rate(adaspace_requests_total[5m])), 1e-9)
      - record: adaspace:nearest_request_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (le) (rate(adaspace_request_seconds_bucket[5m])))
      - record: adaspace:nearest_request_seconds:p50_5m
        expr: histogram_quantile(0.5, sum by (le) (rate(adaspace_request_seconds_bucket[5m])))
      - record: adaspace:grpc_unary_seconds:p99_5m
        expr: histogram_quantile(0.99, sum by (method, le) (rate(adaspace_grpc_request_seconds_bucket{type="unary"}[5m])))
      - record: adaspace:queries:rate5m
        expr: sum(rate(adaspace_queries_total[5m]))

  - name: adaspace.alerts
    rules:
      - alert: AdaspaceDown
        expr: up{job="adaspace"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "adaspace {{ $labels.instance }} is not answering scrapes"
          description: "Prometheus cannot scrape /metrics; the server is down or unreachable."

      - alert: AdaspaceServerErrors
        expr: adaspace:grpc_server_errors:ratio_rate5m > 0.05
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "adaspace: {{ $value | humanizePercentage }} of gRPC calls fail server-side"
          description: "UNKNOWN/INTERNAL/UNAVAILABLE/DATA_LOSS/DEADLINE_EXCEEDED over 5% of calls for 5 minutes (dashboard: Errors by code)."

      - alert: AdaspaceNearestActionsErrors
        expr: adaspace:nearest_request_errors:ratio_rate5m > 0.05 and sum(rate(adaspace_requests_total[5m])) > 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "adaspace: {{ $value | humanizePercentage }} of NearestActions requests get an in-band error"
          description: "Usually a client sending bad rows or a deleted session id; the error messages name the field."

      - alert: AdaspaceResourceExhausted
        expr: sum(increase(adaspace_grpc_requests_total{code="RESOURCE_EXHAUSTED"}[15m])) > 0
        labels:
          severity: warning
        annotations:
          summary: "adaspace refused calls for the sessions limit or the memory budget"
          description: "CreateSession hit --max-sessions or --max-total-points (or a message was too large); delete idle sessions or raise the limit."

      - alert: AdaspaceRefusedSwaps
        expr: increase(adaspace_refused_swaps_total[1h]) > 0
        labels:
          severity: warning
        annotations:
          summary: "adaspace refused {{ $value }} adapted action sets in the last hour"
          description: "An adaptation produced a set worse than the serving one on the same samples; the serving set was kept. The driver should never do this: look at the adaptation logs."

      - alert: AdaspacePersistFailures
        expr: increase(adaspace_persist_failures_total[10m]) > 0
        labels:
          severity: critical
        annotations:
          summary: "adaspace failed to write session snapshots"
          description: "Adapted sets are not swapped in while their snapshot cannot be written (disk full or read-only data directory?)."

      - alert: AdaspaceNearestActionsSlow
        expr: adaspace:nearest_request_seconds:p99_5m > 0.01 and sum(rate(adaspace_request_seconds_count[5m])) > 1
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "adaspace NearestActions p99 is {{ $value | humanizeDuration }}"
          description: "Server time per NearestActions request, p99 over 5 minutes, above 10 ms for 10 minutes."

      - alert: AdaspaceUnaryCallsSlow
        expr: adaspace:grpc_unary_seconds:p99_5m{method!="Adapt", method!="CreateSession"} > 0.25
        for: 10m
        labels:
          severity: warning
        annotations:
          summary: "adaspace {{ $labels.method }} p99 is {{ $value | humanizeDuration }}"
          description: "Unary calls other than Adapt and CreateSession (which adapt trees) should answer in milliseconds."

      - alert: AdaspaceDrainingTooLong
        expr: adaspace_draining == 1
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "adaspace has been draining for 5 minutes"

      - alert: AdaspaceFileDescriptorsNearLimit
        expr: process_open_fds{job="adaspace"} / process_max_fds{job="adaspace"} > 0.8
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "adaspace uses {{ $value | humanizePercentage }} of its file descriptors"
