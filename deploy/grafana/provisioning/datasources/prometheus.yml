# Grafana datasource: the compose Prometheus (docker-compose.yml).
apiVersion: 1
datasources:
  - name: Prometheus
    uid: silo-prometheus
    type: prometheus
    access: proxy
    url: http://prometheus:9090
    isDefault: true
    editable: false
    jsonData:
      timeInterval: 5s
