apiVersion: 1
providers:
  - name: firebim
    folder: firebim
    type: file
    options: { path: /var/lib/grafana/dashboards }
