# adaspace on Kubernetes: one StatefulSet, one pod per replica, each with its own
# PersistentVolumeClaim for --data-dir (every session lives in exactly one pod; its
# file is on that pod's volume). Pods are named adaspace-0, adaspace-1, ... and reach
# each other and their clients through the headless Service (service.yaml) as
# adaspace-N.adaspace.NAMESPACE.svc. Sizing: docs/cluster.md, "Sizing".
#
# Secrets it mounts (create them first; never commit them):
#   kubectl create secret tls adaspace-tls --cert=server.crt --key=server.key
#   kubectl create secret generic adaspace-token --from-file=token=./token
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: adaspace
  labels:
    app.kubernetes.io/name: adaspace
    app.kubernetes.io/component: server
spec:
  serviceName: adaspace
  replicas: 3
  # Sessions are independent, so pods need not start or stop in order.
  podManagementPolicy: Parallel
  updateStrategy:
    type: RollingUpdate
  # Keep the volumes (the sessions) when the set is scaled down or deleted.
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  selector:
    matchLabels:
      app.kubernetes.io/name: adaspace
      app.kubernetes.io/component: server
  template:
    metadata:
      labels:
        app.kubernetes.io/name: adaspace
        app.kubernetes.io/component: server
      annotations:
        # For Prometheus' kubernetes_sd "annotations" convention; the ServiceMonitor in
        # optional/ is the Prometheus Operator's way.
        prometheus.io/scrape: "true"
        prometheus.io/port: "9464"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: health NOT_SERVING, streams get --shutdown-grace-secs (10), then every
      # session is persisted; 30 s leaves room for the writes.
      terminationGracePeriodSeconds: 30
      automountServiceAccountToken: false
      # Spread replicas over nodes, so draining one node takes at most one of them.
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: adaspace
              app.kubernetes.io/component: server
      securityContext:
        # The Dockerfile's user: numeric, so runAsNonRoot can be checked.
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        # The volume is made writable for the group before the pod starts.
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: adaspace
          # Built from the repository's Dockerfile and pushed to your registry.
          image: adaspace:0.1.0
          imagePullPolicy: IfNotPresent
          # The node id (what routing and moves key on) is the StatefulSet ordinal, which the server
          # takes from the hostname (a StatefulSet pod's hostname is its name,
          # adaspace-N); nothing to set here.
          args:
            - serve
            - --listen=0.0.0.0:50051
            - --health-listen=0.0.0.0:8081
            - --metrics-listen=0.0.0.0:9464
            - --data-dir=/data
            - --log-format=json
            - --tls-cert=/etc/adaspace/tls/tls.crt
            - --tls-key=/etc/adaspace/tls/tls.key
            - --auth-token-file=/etc/adaspace/token/token
            - --shutdown-grace-secs=10
            # The default budget is half the *node's* memory (the server cannot see the
            # container's limit): always set it. 2 000 000 points at 512 B = 977 MiB.
            - --max-total-points=2000000
            - --max-sessions=64
            # Up to 64 action dims (a 17-D Humanoid, a 30-D hand): a session's sample
            # buffer is buffer-samples x dims x 8 B, so it holds 25 000 samples (2.5
            # default adaptation intervals) to keep 64 full 64-D buffers in 781 MiB.
            - --max-dims=64
            - --buffer-samples=25000
          ports:
            - name: grpc
              containerPort: 50051
            - name: health
              containerPort: 8081
            - name: metrics
              containerPort: 9464
          # Native gRPC probes (grpc.health.v1). kubelet's probe speaks neither TLS nor a
          # token, so it asks the plaintext health-only listener, which serves nothing
          # else.
          startupProbe:
            # Sessions are restored before anything listens: allow 5 minutes for a big
            # data directory.
            grpc:
              port: 8081
            periodSeconds: 2
            failureThreshold: 150
          readinessProbe:
            grpc:
              port: 8081
              service: adaspace.v1.ActionSpace
            periodSeconds: 5
            timeoutSeconds: 2
            # Two misses, not one: a probe can be slow on a busy node without the pod
            # being unwell; a drain is seen within 10 s either way.
            failureThreshold: 2
          livenessProbe:
            grpc:
              port: 8081
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          resources:
            # Memory: 512 B per budgeted point (the measured adaptation peak, 456 B,
            # rounded up: docs/operations.md "Memory") x 2 000 000 = 977 MiB, + sample buffers at
            # most 64 sessions x 25 000 samples x 64 dims x 8 B = 781 MiB, + 30 MiB
            # (idle server 7.6 MiB, the metrics recorder 15-19 MiB) = 1 788 MiB.
            # Requests = limits: the pod is never the first one evicted for memory.
            # CPU: one core served 765 000 proto-actions/s batched (B = 256) or 12 000
            # single queries/s per stream; the limit is loose because CFS throttling
            # shows up directly in p99.
            requests:
              cpu: "1"
              memory: 2Gi
              ephemeral-storage: 64Mi
            limits:
              cpu: "2"
              memory: 2Gi
              ephemeral-storage: 256Mi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            privileged: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: tls
              mountPath: /etc/adaspace/tls
              readOnly: true
            - name: token
              mountPath: /etc/adaspace/token
              readOnly: true
      volumes:
        - name: tls
          secret:
            secretName: adaspace-tls
            defaultMode: 0440
        - name: token
          secret:
            secretName: adaspace-token
            defaultMode: 0440
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: adaspace
      spec:
        accessModes: ["ReadWriteOnce"]
        # A 2^20-point 3-D session file is 4.8 MB (measured), so the 2 000 000-point
        # budget is ~10 MB on disk, twice that during an atomic rewrite: 1 GiB is room
        # for the quarantined (*.corrupt-*) files too.
        resources:
          requests:
            storage: 1Gi
