# A ccbeta cluster on Kubernetes (docs/CLUSTER.md, "Deploying"): three
# ccbetad nodes as a StatefulSet, one volume each for its database, behind
# a headless Service that gives each pod a stable DNS name
# (ccbetad-0.ccbetad.NAMESPACE.svc.cluster.local), which is its
# --node_id's address (--advertise). etcd is not here: run it from its
# usual chart (e.g. Bitnami's `helm install etcd oci://registry-1.docker.io/bitnamicharts/etcd
# --set replicaCount=3 --set auth.rbac.create=false`), whose headless
# Service names its members etcd-0.etcd-headless, and so on, as below.
#
# The image: ccbetad built from this tree (deploy/Dockerfile); set it below.
# Clients reach any node (each answers Locate and names a table's primary);
# give them all three as seeds.
#
# Not tested against a real Kubernetes here (none runs on this machine):
# tests/deploy/cluster_manifests_test.py checks the structure, and that
# every flag below is one ccbetad takes.
apiVersion: v1
kind: Service
metadata:
  name: ccbetad
  labels:
    app.kubernetes.io/name: ccbetad
spec:
  clusterIP: None  # headless: a DNS name per pod
  publishNotReadyAddresses: true  # a node's name resolves while it starts
  selector:
    app.kubernetes.io/name: ccbetad
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
    - name: metrics
      port: 9090
      targetPort: metrics
---
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: ccbetad
spec:
  # One node down at a time: its tables fail over to in-sync replicas.
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: ccbetad
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: ccbetad
  labels:
    app.kubernetes.io/name: ccbetad
spec:
  serviceName: ccbetad
  replicas: 3
  # Nodes start and stop in parallel: a node needs no other to start.
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: ccbetad
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ccbetad
    spec:
      # Each node on a machine of its own: replicas on one machine fail together.
      affinity:
        podAntiAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            - labelSelector:
                matchLabels:
                  app.kubernetes.io/name: ccbetad
              topologyKey: kubernetes.io/hostname
      # A SIGTERM revokes the node's lease first; its final commit follows.
      terminationGracePeriodSeconds: 30
      # The image runs as its own user, ccbeta; the volume is made its own
      # first (a fresh volume is root's).
      initContainers:
        - name: own-the-volume
          image: ccbeta/ccbetad:latest
          securityContext:
            runAsUser: 0
          command: [chown, "ccbeta:ccbeta", /var/lib/ccbeta]
          volumeMounts:
            - name: data
              mountPath: /var/lib/ccbeta
      containers:
        - name: ccbetad
          image: ccbeta/ccbetad:latest  # built from deploy/Dockerfile
          # After the image's entrypoint: ccbetad --listen=0.0.0.0:50051
          # --db=/var/lib/ccbeta/ccbeta.db --backup_dir=/var/lib/ccbeta/backups
          args:
            - --metrics_listen=0.0.0.0:9090
            - --etcd=etcd-0.etcd-headless:2379,etcd-1.etcd-headless:2379,etcd-2.etcd-headless:2379
            - --node_id=$(POD_NAME)
            - --advertise=$(POD_NAME).ccbetad.$(POD_NAMESPACE).svc.cluster.local:50051
            - --node_lease=3s
            - --replicas=2
            - --replication=sync
            - --replica_timeout=2s
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: POD_NAMESPACE
              valueFrom:
                fieldRef:
                  fieldPath: metadata.namespace
          ports:
            - name: grpc
              containerPort: 50051
            - name: metrics
              containerPort: 9090
          # grpc.health.v1, which ccbetad serves.
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 5
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 1Gi
          volumeMounts:
            - name: data
              mountPath: /var/lib/ccbeta
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
