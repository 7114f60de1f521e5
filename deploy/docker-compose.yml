# firebim on one host: the Zenoh router, two coordinators, the nine stages, the portfolio service with
# PostgreSQL, Prometheus and Grafana. Every bus link is mutual TLS and each service has its own identity
# (its certificate's common name), which the router's access rules know it by (firebim/runtime/security.py):
#   firebim certs init deploy/certs        # once: CA, one certificate per service, the database password
#   docker compose -f deploy/docker-compose.yml up --build --scale segment=2
# Each service sees only its own key (compose secrets, in /run/secrets); no secret is in the image or the
# environment. Clients on the host: --set bus.connect='["tls/localhost:7447"]' --set bus.certs=deploy/certs
# (identity submitter).
x-service: &service
  image: firebim:latest
  build: { context: .., dockerfile: deploy/Dockerfile }
  restart: unless-stopped
  environment:
    FIREBIM__BUS__CONNECT: '["tls/zenoh:7447"]'
    FIREBIM__BUS__CERTS: /run/secrets
    FIREBIM__STORE__ROOT: /var/lib/firebim/cache
  depends_on: [zenoh, coordinator]

services:
  # the router is firebim's own (`firebim serve router`): the access rules are built from the same code the
  # tests run, and refusals are counted (firebim_router_denied_messages_total)
  zenoh:
    image: firebim:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["serve", "router"]
    restart: unless-stopped
    environment:
      FIREBIM__BUS__LISTEN: '["tls/0.0.0.0:7447"]'
      FIREBIM__BUS__CERTS: /run/secrets
    secrets: [{source: ca, target: ca.pem}, {source: router-cert, target: router.pem}, {source: router-key, target: router.key}]
    ports: ["7447:7447"]
  # Two coordinators serve one queue in PostgreSQL (its own database, firebim_queue) and one blob store (the
  # firebim-state volume, which both mount): either may stop or die and the other carries every survey on.
  coordinator:
    image: firebim:latest
    build: { context: .., dockerfile: deploy/Dockerfile }
    command: ["serve", "coordinator"]
    restart: unless-stopped
    deploy: { replicas: 2 }
    environment:
      FIREBIM__BUS__CONNECT: '["tls/zenoh:7447"]'
      FIREBIM__BUS__CERTS: /run/secrets
      FIREBIM__QUEUE__URL_FILE: /run/secrets/queue-db-url
      FIREBIM__STORE__ROOT: /var/lib/firebim/store
    secrets: [{source: ca, target: ca.pem}, {source: coordinator-cert, target: coordinator.pem}, {source: coordinator-key, target: coordinator.key}, queue-db-url]
    volumes: ["firebim-state:/var/lib/firebim"]
    depends_on: [zenoh, postgres]
  ingest: { <<: *service, command: ["serve", "ingest"], secrets: [{source: ca, target: ca.pem}, {source: ingest-cert, target: ingest.pem}, {source: ingest-key, target: ingest.key}] }
  split: { <<: *service, command: ["serve", "split"], secrets: [{source: ca, target: ca.pem}, {source: split-cert, target: split.pem}, {source: split-key, target: split.key}] }
  segment: { <<: *service, command: ["serve", "segment"], secrets: [{source: ca, target: ca.pem}, {source: segment-cert, target: segment.pem}, {source: segment-key, target: segment.key}] }
  merge: { <<: *service, command: ["serve", "merge"], secrets: [{source: ca, target: ca.pem}, {source: merge-cert, target: merge.pem}, {source: merge-key, target: merge.key}] }
  reconstruct: { <<: *service, command: ["serve", "reconstruct"], secrets: [{source: ca, target: ca.pem}, {source: reconstruct-cert, target: reconstruct.pem}, {source: reconstruct-key, target: reconstruct.key}] }
  align: { <<: *service, command: ["serve", "align"], secrets: [{source: ca, target: ca.pem}, {source: align-cert, target: align.pem}, {source: align-key, target: align.key}] }
  project: { <<: *service, command: ["serve", "project"], secrets: [{source: ca, target: ca.pem}, {source: project-cert, target: project.pem}, {source: project-key, target: project.key}] }
  cluster: { <<: *service, command: ["serve", "cluster"], secrets: [{source: ca, target: ca.pem}, {source: cluster-cert, target: cluster.pem}, {source: cluster-key, target: cluster.key}] }
  bim-writer: { <<: *service, command: ["serve", "bim-writer"], secrets: [{source: ca, target: ca.pem}, {source: bim-writer-cert, target: bim-writer.pem}, {source: bim-writer-key, target: bim-writer.key}] }
  # Portfolio: buildings, inbox intake (./inbox/<building id>/), history and schedules, on PostgreSQL.
  portfolio:
    <<: *service
    command: ["serve", "portfolio"]
    environment:
      FIREBIM__BUS__CONNECT: '["tls/zenoh:7447"]'
      FIREBIM__BUS__CERTS: /run/secrets
      FIREBIM__STORE__ROOT: /var/lib/firebim/cache
      FIREBIM__PORTFOLIO__DB_FILE: /run/secrets/portfolio-db-url
      FIREBIM__PORTFOLIO__INBOX: /var/lib/firebim/inbox
      FIREBIM__PORTFOLIO__RESULTS: /var/lib/firebim/inbox/.results
    secrets: [{source: ca, target: ca.pem}, {source: portfolio-cert, target: portfolio.pem}, {source: portfolio-key, target: portfolio.key}, portfolio-db-url]
    volumes: ["./inbox:/var/lib/firebim/inbox"]
    depends_on: [zenoh, coordinator, postgres]
  postgres:
    image: postgres:15
    environment: { POSTGRES_USER: firebim, POSTGRES_PASSWORD_FILE: /run/secrets/postgres-password, POSTGRES_DB: firebim }
    secrets: [postgres-password]
    volumes: ["portfolio-db:/var/lib/postgresql/data", "./postgres-init:/docker-entrypoint-initdb.d:ro"]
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
# made by `firebim certs init deploy/certs` (deploy/certs is not in git)
secrets:
  ca: { file: ./certs/ca.pem }
  router-cert: { file: ./certs/router.pem }
  router-key: { file: ./certs/router.key }
  coordinator-cert: { file: ./certs/coordinator.pem }
  coordinator-key: { file: ./certs/coordinator.key }
  portfolio-cert: { file: ./certs/portfolio.pem }
  portfolio-key: { file: ./certs/portfolio.key }
  ingest-cert: { file: ./certs/ingest.pem }
  ingest-key: { file: ./certs/ingest.key }
  split-cert: { file: ./certs/split.pem }
  split-key: { file: ./certs/split.key }
  segment-cert: { file: ./certs/segment.pem }
  segment-key: { file: ./certs/segment.key }
  merge-cert: { file: ./certs/merge.pem }
  merge-key: { file: ./certs/merge.key }
  reconstruct-cert: { file: ./certs/reconstruct.pem }
  reconstruct-key: { file: ./certs/reconstruct.key }
  align-cert: { file: ./certs/align.pem }
  align-key: { file: ./certs/align.key }
  project-cert: { file: ./certs/project.pem }
  project-key: { file: ./certs/project.key }
  cluster-cert: { file: ./certs/cluster.pem }
  cluster-key: { file: ./certs/cluster.key }
  bim-writer-cert: { file: ./certs/bim-writer.pem }
  bim-writer-key: { file: ./certs/bim-writer.key }
  postgres-password: { file: ./certs/postgres-password }
  portfolio-db-url: { file: ./certs/portfolio-db-url }
  queue-db-url: { file: ./certs/queue-db-url }
