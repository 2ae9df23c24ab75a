# The Zenoh router robots connect to (as compose.yaml's zenoh-router): the replicas are its clients, so a
# query for terrain/<model>/predict reaches one of them and a robot's stream reaches the stream consumer.
# Open to anyone who reaches :7447; to require logins / TLS, see docs/zenoh.md "Security".
# One router: two unmeshed routers behind one Service would split the fleet in two, hence Recreate too.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: zenoh-router
  namespace: terrain
  labels:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/component: router
spec:
  replicas: 1
  strategy:
    type: Recreate
  selector:
    matchLabels:
      app.kubernetes.io/name: zenoh-router
      app.kubernetes.io/component: router
  template:
    metadata:
      labels:
        app.kubernetes.io/name: zenoh-router
        app.kubernetes.io/component: router
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: zenohd
          image: eclipse/zenoh:1.9.0  # any Zenoh 1.x router; the service uses eclipse-zenoh 1.x
          imagePullPolicy: Always
          args: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
          ports:
            - name: zenoh
              containerPort: 7447
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: zenoh
            periodSeconds: 10
          livenessProbe:
            tcpSocket:
              port: zenoh
            periodSeconds: 10
            failureThreshold: 3
          # Every scan of every robot passes through here: ~2 MB per KITTI scan, 20 MB/s per robot at 10 Hz
          # (docs/deploy.md, "Capacity"); network, not CPU, is what a large fleet runs out of first.
          resources:
            requests:
              cpu: "1"
              memory: 256Mi
            limits:
              cpu: "2"
              memory: 1Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            runAsNonRoot: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: tmp
          emptyDir:
            sizeLimit: 16Mi
---
# Inside the cluster only. Robots outside reach the router through a LoadBalancer / NodePort Service of your
# own or an ingress for TCP (docs/deploy.md, "Fleet layout"); turn on Zenoh authentication first.
apiVersion: v1
kind: Service
metadata:
  name: zenoh-router
  namespace: terrain
  labels:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/component: router
spec:
  selector:
    app.kubernetes.io/name: zenoh-router
    app.kubernetes.io/component: router
  ports:
    - name: zenoh
      port: 7447
      targetPort: zenoh
      protocol: TCP
