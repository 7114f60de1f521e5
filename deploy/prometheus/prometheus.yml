# Scrapes every firebim service's /metrics (port 9464 in the containers).
global:
  scrape_interval: 5s
scrape_configs:
  - job_name: firebim
    dns_sd_configs:
      - names: [coordinator, ingest, split, segment, merge, reconstruct, align, project, cluster, bim-writer, portfolio]
        type: A
        port: 9464
