# The planner as a KServe custom predictor (serverless mode: Knative scales it on concurrency,
# as ../base/hpa.yaml does through the Prometheus adapter). The container is the image of the
# Dockerfile with the demo bundle baked in; the Secret `artemis-api-key` must exist.
#   kubectl apply -f deploy/kubernetes/kserve/inferenceservice.yaml
apiVersion: serving.kserve.io/v1beta1
kind: InferenceService
metadata:
  name: artemis-planner
  labels:
    app.kubernetes.io/name: artemis-planner
spec:
  predictor:
    minReplicas: 1
    maxReplicas: 10
    # One request per planning run (ARTEMIS_WORKERS) is the scaling target; Knative's
    # queue-proxy lets at most workers + queue size (1 + 8) into a pod, which the service
    # would refuse beyond with 503.
    scaleMetric: concurrency
    scaleTarget: 1
    containerConcurrency: 9
    timeout: 60
    securityContext:
      runAsNonRoot: true
      runAsUser: 10001
      runAsGroup: 10001
      seccompProfile:
        type: RuntimeDefault
    containers:
      - name: kserve-container
        image: artemis-planner:latest
        ports:
          - containerPort: 8000
            protocol: TCP
        env:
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
        resources:
          requests:
            cpu: "2"
            memory: 1Gi
          limits:
            cpu: "2"
            memory: 1Gi
        # Knative probes the container's one port (a probe may name no other); /readyz
        # answers 503 until warm-up has run.
        readinessProbe:
          httpGet:
            path: /readyz
            port: 8000
          periodSeconds: 2
          timeoutSeconds: 2
        livenessProbe:
          httpGet:
            path: /healthz
            port: 8000
          periodSeconds: 10
          timeoutSeconds: 3
          failureThreshold: 3
        securityContext:
          allowPrivilegeEscalation: false
          readOnlyRootFilesystem: true
          capabilities:
            drop: ["ALL"]
        volumeMounts:
          - name: tmp
            mountPath: /tmp
    # The writable /tmp under a read-only root: Knative allows emptyDir volumes where its
    # `kubernetes.podspec-volumes-emptydir` feature is enabled (config-features).
    volumes:
      - name: tmp
        emptyDir:
          sizeLimit: 64Mi
