# firebim on Kubernetes: router, coordinator (StatefulSet), a Deployment per stage, KEDA for segment.
# Generated from deploy/k8s (edit here; keep one name for folder = image = deployment = service).
# Every bus link is mutual TLS, one identity per service (its certificate's common name), checked by the
# router's access rules (firebim/runtime/security.py). Make the certificates once and give each workload
# only its own (a Secret firebim-certs-ID holding ca.pem, ID.pem, ID.key):
#   firebim certs init certs --hosts zenoh,zenoh.firebim.svc,localhost
#   for id in router coordinator portfolio ingest split segment merge reconstruct align project cluster bim-writer; do
#     kubectl -n firebim create secret generic firebim-certs-$id --from-file=certs/ca.pem \
#       --from-file=certs/$id.pem --from-file=certs/$id.key; done
apiVersion: v1
kind: Namespace
metadata:
  name: firebim
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenoh
  namespace: firebim
  labels:
    app: zenoh
spec:
  replicas: 1
  selector:
    matchLabels:
      app: zenoh
  template:
    metadata:
      labels:
        app: zenoh
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      containers:
      - name: zenoh
        image: firebim:latest
        args:
        - serve
        - router
        ports:
        - containerPort: 7447
          name: zenoh
        - containerPort: 9464
          name: metrics
        livenessProbe:
          tcpSocket:
            port: 7447
          periodSeconds: 10
        resources:
          requests:
            cpu: 250m
            memory: 256Mi
          limits:
            cpu: '2'
            memory: 1Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
        volumeMounts:
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
        env:
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__BUS__LISTEN
          value: '["tls/0.0.0.0:7447"]'
        - name: FIREBIM__METRICS_PORT
          value: '9464'
      volumes:
      - name: certs
        secret:
          secretName: firebim-certs-router
          defaultMode: 288
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
---
apiVersion: v1
kind: Service
metadata:
  name: zenoh
  namespace: firebim
spec:
  selector:
    app: zenoh
  ports:
  - name: zenoh
    port: 7447
---
# Two coordinators serve one queue in PostgreSQL (secret firebim-queue, key db-url: its own database, e.g.
# firebim_queue) and one blob store (PVC firebim-store, ReadWriteMany): either may be rescheduled or die and the
# other carries every survey on.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: coordinator
  namespace: firebim
  labels:
    app: coordinator
spec:
  replicas: 2
  selector:
    matchLabels:
      app: coordinator
  template:
    metadata:
      labels:
        app: coordinator
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: coordinator
        image: firebim:latest
        args:
        - serve
        - coordinator
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__QUEUE__URL
          valueFrom:
            secretKeyRef:
              name: firebim-queue
              key: db-url
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/state/store
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 500m
            memory: 1Gi
          limits:
            cpu: '2'
            memory: 4Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: state
          mountPath: /var/lib/firebim/state
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: state
        persistentVolumeClaim:
          claimName: firebim-store
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-coordinator
          defaultMode: 288
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: firebim-store
  namespace: firebim
spec:
  accessModes:
  - ReadWriteMany
  resources:
    requests:
      storage: 50Gi
---
apiVersion: v1
kind: Service
metadata:
  name: coordinator
  namespace: firebim
spec:
  selector:
    app: coordinator
  ports:
  - name: metrics
    port: 9464
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: ingest
  namespace: firebim
  labels:
    app: ingest
spec:
  replicas: 1
  selector:
    matchLabels:
      app: ingest
  template:
    metadata:
      labels:
        app: ingest
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: ingest
        image: firebim:latest
        args:
        - serve
        - ingest
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 250m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-ingest
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: split
  namespace: firebim
  labels:
    app: split
spec:
  replicas: 1
  selector:
    matchLabels:
      app: split
  template:
    metadata:
      labels:
        app: split
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: split
        image: firebim:latest
        args:
        - serve
        - split
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 250m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-split
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: segment
  namespace: firebim
  labels:
    app: segment
spec:
  replicas: 2
  selector:
    matchLabels:
      app: segment
  template:
    metadata:
      labels:
        app: segment
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: segment
        image: firebim:latest
        args:
        - serve
        - segment
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: '1'
            memory: 2Gi
          limits:
            cpu: '2'
            memory: 4Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-segment
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: merge
  namespace: firebim
  labels:
    app: merge
spec:
  replicas: 1
  selector:
    matchLabels:
      app: merge
  template:
    metadata:
      labels:
        app: merge
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: merge
        image: firebim:latest
        args:
        - serve
        - merge
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 250m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-merge
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: reconstruct
  namespace: firebim
  labels:
    app: reconstruct
spec:
  replicas: 1
  selector:
    matchLabels:
      app: reconstruct
  template:
    metadata:
      labels:
        app: reconstruct
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: reconstruct
        image: firebim:latest
        args:
        - serve
        - reconstruct
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: '2'
            memory: 4Gi
          limits:
            cpu: '4'
            memory: 16Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-reconstruct
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: align
  namespace: firebim
  labels:
    app: align
spec:
  replicas: 1
  selector:
    matchLabels:
      app: align
  template:
    metadata:
      labels:
        app: align
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: align
        image: firebim:latest
        args:
        - serve
        - align
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 500m
            memory: 1Gi
          limits:
            cpu: '1'
            memory: 4Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-align
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: project
  namespace: firebim
  labels:
    app: project
spec:
  replicas: 1
  selector:
    matchLabels:
      app: project
  template:
    metadata:
      labels:
        app: project
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: project
        image: firebim:latest
        args:
        - serve
        - project
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 250m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-project
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: cluster
  namespace: firebim
  labels:
    app: cluster
spec:
  replicas: 1
  selector:
    matchLabels:
      app: cluster
  template:
    metadata:
      labels:
        app: cluster
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: cluster
        image: firebim:latest
        args:
        - serve
        - cluster
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 250m
            memory: 512Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-cluster
          defaultMode: 288
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: bim-writer
  namespace: firebim
  labels:
    app: bim-writer
spec:
  replicas: 1
  selector:
    matchLabels:
      app: bim-writer
  template:
    metadata:
      labels:
        app: bim-writer
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      terminationGracePeriodSeconds: 30
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: bim-writer
        image: firebim:latest
        args:
        - serve
        - bim-writer
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 500m
            memory: 1Gi
          limits:
            cpu: '1'
            memory: 4Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-bim-writer
          defaultMode: 288
---
apiVersion: keda.sh/v1alpha1
kind: ScaledObject
metadata:
  name: segment
  namespace: firebim
spec:
  scaleTargetRef:
    name: segment
  minReplicaCount: 1
  maxReplicaCount: 16
  cooldownPeriod: 120
  triggers:
  - type: prometheus
    metadata:
      serverAddress: http://prometheus.monitoring:9090
      query: sum(firebim_coordinator_queue_depth_tasks{stage="segment"})
      threshold: '50'
---
# Portfolio service: buildings, survey intake from the inbox volume, history, schedules. Its store is
# PostgreSQL (the URL from the Secret firebim-portfolio, key db-url), so the CLI works from any host.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: portfolio
  namespace: firebim
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app: portfolio
  template:
    metadata:
      labels:
        app: portfolio
      annotations:
        prometheus.io/scrape: 'true'
        prometheus.io/port: '9464'
    spec:
      securityContext:
        runAsNonRoot: true
        fsGroup: 10001
      containers:
      - name: portfolio
        image: firebim:latest
        args:
        - serve
        - portfolio
        env:
        - name: FIREBIM__BUS__CONNECT
          value: '["tls/zenoh:7447"]'
        - name: FIREBIM__BUS__CERTS
          value: /etc/firebim/certs
        - name: FIREBIM__METRICS_PORT
          value: '9464'
        - name: FIREBIM__STORE__ROOT
          value: /var/lib/firebim/cache
        - name: FIREBIM__PORTFOLIO__DB
          valueFrom:
            secretKeyRef:
              name: firebim-portfolio
              key: db-url
        - name: FIREBIM__PORTFOLIO__INBOX
          value: /var/lib/firebim/inbox
        - name: FIREBIM__PORTFOLIO__RESULTS
          value: /var/lib/firebim/inbox/.results
        ports:
        - name: metrics
          containerPort: 9464
        livenessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 10
          failureThreshold: 6
        readinessProbe:
          httpGet:
            path: /metrics
            port: metrics
          periodSeconds: 5
        resources:
          requests:
            cpu: 100m
            memory: 256Mi
          limits:
            cpu: '1'
            memory: 2Gi
        securityContext:
          runAsNonRoot: true
          runAsUser: 10001
          readOnlyRootFilesystem: true
          allowPrivilegeEscalation: false
          capabilities:
            drop:
            - ALL
        volumeMounts:
        - name: inbox
          mountPath: /var/lib/firebim/inbox
        - name: tmp
          mountPath: /tmp
        - name: cache
          mountPath: /var/lib/firebim/cache
        - name: certs
          mountPath: /etc/firebim/certs
          readOnly: true
      volumes:
      - name: inbox
        persistentVolumeClaim:
          claimName: firebim-inbox
      - name: tmp
        emptyDir: {}
      - name: cache
        emptyDir: {}
      - name: certs
        secret:
          secretName: firebim-certs-portfolio
          defaultMode: 288
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: firebim-inbox
  namespace: firebim
spec:
  accessModes:
  - ReadWriteMany
  resources:
    requests:
      storage: 500Gi
