# The one consumer of the robot streams (compose.yaml's `streams`): subscribes to robot/*/lidar/points
# through the router and publishes robot/<id>/terrain/{predicted,extended}. The same image and settings as
# the replicas (terrain.yaml) but TERRAIN_ZENOH_STREAM_ENABLED=true. It also answers HTTP and Zenoh queries;
# the `terrain-streams` Service below exists for its /metrics, and is not what HTTP tools use.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: terrain-streams
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: streams
spec:
  # One replica, never two at once (Recreate: the old pod is gone before the new one starts): every robot
  # stream has one consumer, so each scan is answered once, in order, latest only. A second consumer would
  # answer each scan twice and two answers of one robot could overtake each other. No autoscaler, no PDB:
  # while it restarts robots keep publishing and the first scan after it is back is answered (latest-only,
  # no backlog). Its capacity is one replica's (docs/deploy.md, "Capacity").
  replicas: 1
  revisionHistoryLimit: 5
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: terrain-extension
      app.kubernetes.io/component: streams
  template:
    metadata:
      labels:
        app.kubernetes.io/name: terrain-extension
        app.kubernetes.io/component: streams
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
              value: "true"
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
apiVersion: v1
kind: Service
metadata:
  name: terrain-streams
  namespace: terrain
  labels:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: streams
spec:
  selector:
    app.kubernetes.io/name: terrain-extension
    app.kubernetes.io/component: streams
  ports:
    - name: http
      port: 8000
      targetPort: http
      protocol: TCP
