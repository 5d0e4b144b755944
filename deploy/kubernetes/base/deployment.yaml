apiVersion: apps/v1
kind: Deployment
metadata:
  name: artemis-planner
  labels:
    app.kubernetes.io/name: artemis-planner
    app.kubernetes.io/component: planner
spec:
  replicas: 2
  revisionHistoryLimit: 5
  selector:
    matchLabels:
      app.kubernetes.io/name: artemis-planner
  # A rolling update starts the new pod first and removes an old one only once the new one
  # is ready: serving capacity never drops below the replica count.
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: artemis-planner
        app.kubernetes.io/component: planner
      # For a Prometheus that discovers pods by annotation (the community chart's
      # `kubernetes-pods` job); with the Prometheus operator use a PodMonitor (docs/deploy.md).
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "8000"
        prometheus.io/path: /metrics
    spec:
      automountServiceAccountToken: false
      # preStop pause (10 s) + the service's drain (ARTEMIS_SHUTDOWN_GRACE_S, 30 s) + 5 s: the
      # kubelet's SIGKILL never cuts a drain short.
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001  # the image's `artemis` user
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: artemis-planner
      containers:
        - name: planner
          image: artemis-planner
          imagePullPolicy: IfNotPresent
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            # ARTEMIS_THREADS is left unset on purpose: the service derives its intra-op
            # threads from the container's CPU quota (= limits.cpu below, service/cpu.py) and
            # warm-up keeps 1 thread per graph group where that is faster. One planning run at
            # a time; up to 8 more requests wait, beyond that 503 with Retry-After.
            - name: ARTEMIS_WORKERS
              value: "1"
            - name: ARTEMIS_QUEUE_SIZE
              value: "8"
            - name: ARTEMIS_SHUTDOWN_GRACE_S
              value: "30"
            - name: ARTEMIS_HOST
              value: "0.0.0.0"
            - name: ARTEMIS_PORT
              value: "8000"
            - name: ARTEMIS_API_KEY
              valueFrom:
                secretKeyRef:
                  name: artemis-api-key
                  key: api-key
          # requests = limits, whole CPUs: Guaranteed QoS (exclusive cores under the static
          # CPU manager) and a CPU quota the service sizes its threads from.
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 1Gi
          # /readyz answers 503 until warm-up has run; the startup probe gives it 120 s before
          # liveness takes over.
          startupProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 60
          readinessProbe:
            httpGet:
              path: /readyz
              port: http
            periodSeconds: 5
            timeoutSeconds: 2
            failureThreshold: 2
          livenessProbe:
            httpGet:
              path: /healthz
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          # Endpoints are removed asynchronously when a pod starts terminating: keep serving
          # for 10 s so that no load balancer sends a request to a closed port, then SIGTERM
          # starts the drain (in-flight requests finish within ARTEMIS_SHUTDOWN_GRACE_S).
          lifecycle:
            preStop:
              exec:
                command: ["sleep", "10"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 64Mi
