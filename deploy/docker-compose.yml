# firebim on one host: the Zenoh router, the coordinator, the nine stages, the portfolio service with
# PostgreSQL, Prometheus and Grafana.
#   docker compose -f deploy/docker-compose.yml up --build --scale segment=2
x-service: &service
  image: firebim:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  restart: unless-stopped
  environment:
    FIREBIM__BUS__CONNECT: '["tcp/zenoh:7447"]'
    FIREBIM__STORE__ROOT: /var/lib/firebim/cache
  depends_on: [zenoh, coordinator]

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes: ["./zenoh/router.json5:/etc/zenoh/router.json5:ro"]
    ports: ["7447:7447"]
  coordinator:
    image: firebim:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["serve", "coordinator"]
    environment:
      FIREBIM__BUS__CONNECT: '["tcp/zenoh:7447"]'
      FIREBIM__QUEUE__DB_PATH: /var/lib/firebim/queue.sqlite
      FIREBIM__STORE__ROOT: /var/lib/firebim/store
    volumes: ["firebim-state:/var/lib/firebim"]
    depends_on: [zenoh]
  ingest: { <<: *service, command: ["serve", "ingest"] }
  split: { <<: *service, command: ["serve", "split"] }
  segment: { <<: *service, command: ["serve", "segment"] }
  merge: { <<: *service, command: ["serve", "merge"] }
  reconstruct: { <<: *service, command: ["serve", "reconstruct"] }
  align: { <<: *service, command: ["serve", "align"] }
  project: { <<: *service, command: ["serve", "project"] }
  cluster: { <<: *service, command: ["serve", "cluster"] }
  bim-writer: { <<: *service, command: ["serve", "bim-writer"] }
  # Portfolio: buildings, inbox intake (./inbox/<building id>/), history and schedules, on PostgreSQL.
  portfolio:
    <<: *service
    command: ["serve", "portfolio"]
    environment:
      FIREBIM__BUS__CONNECT: '["tcp/zenoh:7447"]'
      FIREBIM__STORE__ROOT: /var/lib/firebim/cache
      FIREBIM__PORTFOLIO__DB: postgresql://firebim:firebim@postgres/firebim
      FIREBIM__PORTFOLIO__INBOX: /var/lib/firebim/inbox
      FIREBIM__PORTFOLIO__RESULTS: /var/lib/firebim/inbox/.results
    volumes: ["./inbox:/var/lib/firebim/inbox"]
    depends_on: [zenoh, coordinator, postgres]
  postgres:
    image: postgres:15
    environment: { POSTGRES_USER: firebim, POSTGRES_PASSWORD: firebim, POSTGRES_DB: firebim }
    volumes: ["portfolio-db:/var/lib/postgresql/data"]
  prometheus:
    image: prom/prometheus:v3.5.0
    volumes: ["./prometheus/prometheus.yml:/etc/prometheus/prometheus.yml:ro"]
    ports: ["9090:9090"]
  grafana:
    image: grafana/grafana:12.1.0
    environment: { GF_AUTH_ANONYMOUS_ENABLED: "true" }
    volumes:
      - "./grafana/provisioning:/etc/grafana/provisioning:ro"
      - "./grafana/dashboards:/var/lib/grafana/dashboards:ro"
    ports: ["3000:3000"]
volumes:
  firebim-state: {}
  portfolio-db: {}
