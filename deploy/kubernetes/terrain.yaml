# The service replicas (compose.yaml's `terrain`): HTTP behind the `terrain` Service and Zenoh queryables
# (terrain/<model>/predict) as clients of the router. They do not subscribe to the robot streams, else each
# scan would be answered once per replica: terrain-streams (streams.yaml) does. The autoscaler (hpa.yaml)
# sets the replica count. Settings: TERRAIN_* (service/config.py; docs/service.md has the table); the image
# sets TERRAIN_HTTP_HOST=0.0.0.0, TERRAIN_HTTP_PORT=8000 and TERRAIN_MODEL_STORE=/models.
# Sizes (resources, probes) come from bench/results/footprint.json; tests/deploy/test_k8s_manifests.py
# checks them against it and these settings against compose.yaml and Settings.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: replica
spec:
  replicas: 3  # the autoscaler's minReplicas; it owns the count once applied
  revisionHistoryLimit: 5
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 0  # a new pod is ready (model loaded, warmed up) before an old one goes
  selector:
    matchLabels:
      app.kubernetes.io/name: terrain-extension
      app.kubernetes.io/component: replica
  template:
    metadata:
      labels:
        app.kubernetes.io/name: terrain-extension
        app.kubernetes.io/component: replica
    spec:
      automountServiceAccountToken: false  # the service never talks to the Kubernetes API
      # > preStop sleep (5 s) + TERRAIN_DRAIN_S (1 s) + TERRAIN_GRACEFUL_TIMEOUT_S (30 s): the kubelet's
      # clock starts at preStop, and SIGKILL after it would cut accepted requests (compose: 40 s from SIGTERM).
      terminationGracePeriodSeconds: 45
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001  # the Dockerfile's `terrain` user
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      topologySpreadConstraints:
        - maxSkew: 1
          topologyKey: kubernetes.io/hostname
          whenUnsatisfiable: ScheduleAnyway
          labelSelector:
            matchLabels:
              app.kubernetes.io/name: terrain-extension
              app.kubernetes.io/component: replica
      containers:
        - name: terrain
          image: terrain-extension:0.1.0
          imagePullPolicy: Always
          ports:
            - name: http
              containerPort: 8000
              protocol: TCP
          env:
            - name: TERRAIN_ZENOH_MODE
              value: client
            - name: TERRAIN_ZENOH_CONNECT
              value: '["tcp/zenoh-router:7447"]'
            - name: TERRAIN_ZENOH_LISTEN
              value: "[]"
            - name: TERRAIN_ZENOH_STREAM_ENABLED
              value: "false"
            - name: TERRAIN_GRACEFUL_TIMEOUT_S
              value: "30"
            - name: TERRAIN_DRAIN_S
              value: "1"
            # os.cpu_count() in a container is the node's, not the CPU limit: set the threads to the 2 cores
            # below (one left to preprocessing; a batch alone in flight gets both), as benchmarked.
            - name: TERRAIN_TORCH_THREADS
              value: "1"
            - name: TERRAIN_TORCH_THREADS_IDLE
              value: "2"
          resources:
            requests:
              cpu: "2"  # the benchmark's 2 cores: bench/results/service.json's scans/s per replica hold for it
              memory: 1Gi
            limits:
              cpu: "2"
              memory: 2Gi
          # Start-up (import, model load, warm-up; HTTP answers only then): at most 13 s in
          # bench/results/footprint.json, on a loaded 2-core machine. 60 s here; liveness waits for it.
          startupProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 2
            timeoutSeconds: 2
            failureThreshold: 30
          # The image's HEALTHCHECK (interval 10 s, timeout 3 s, 3 retries): out of the Service while no
          # model is ready (or while draining), restarted only when the process stops answering at all.
          readinessProbe:
            httpGet:
              path: /v2/health/ready
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          livenessProbe:
            httpGet:
              path: /v2/health/live
              port: http
            periodSeconds: 10
            timeoutSeconds: 3
            failureThreshold: 3
          lifecycle:
            # Endpoint removal and SIGTERM start at the same moment; the sleep lets kube-proxy and load
            # balancers drop this pod first, so no new request arrives after the listener has closed.
            preStop:
              exec:
                command: ["sleep", "5"]
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: model-store
              mountPath: /models
              readOnly: true
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: model-store
          persistentVolumeClaim:
            claimName: terrain-model-store
            readOnly: true
        - name: tmp  # the root filesystem is read-only; Python and torch may want a scratch folder
          emptyDir:
            sizeLimit: 64Mi
---
# What HTTP tools use (compose.yaml's nginx `lb`): kube-proxy spreads connections over the ready replicas.
apiVersion: v1
kind: Service
metadata:
  name: terrain
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: replica
spec:
  selector:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: replica
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
