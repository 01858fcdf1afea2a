# Loads every dashboard JSON in /var/lib/grafana/dashboards (deploy/grafana/dashboards).
apiVersion: 1
providers:
  - name: adaspace
    folder: adaspace
    type: file
    disableDeletion: true
    allowUiUpdates: false
    options:
      path: /var/lib/grafana/dashboards
