# The ops kit's Prometheus (compose.yaml), with the uid the dashboard refers to.
apiVersion: 1
datasources:
  - name: Prometheus
    uid: adaspace-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
