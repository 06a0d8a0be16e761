# Grafana dashboard provider: loads deploy/grafana/dashboards/*.json (mounted read-only).
apiVersion: 1
providers:
  - name: silo
    folder: SILO
    type: file
    disableDeletion: true
    allowUiUpdates: false
    updateIntervalSeconds: 30
    options:
      path: /var/lib/grafana/dashboards
      foldersFromFilesStructure: false
