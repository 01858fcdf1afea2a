# For clusters running the Prometheus Operator (the ServiceMonitor CRD): scrape every
# replica's /metrics through the headless Service. Not in the base directory, so
# `kubectl apply -f deploy/kubernetes/` works on clusters without the CRD; the pod
# annotations cover plain Prometheus.
apiVersion: monitoring.coreos.com/v1
kind: ServiceMonitor
metadata:
  name: adaspace
  labels:
    app.kubernetes.io/name: adaspace
spec:
  selector:
    matchLabels:
      app.kubernetes.io/name: adaspace
      app.kubernetes.io/component: server
  endpoints:
    - port: metrics
      path: /metrics
      interval: 15s
