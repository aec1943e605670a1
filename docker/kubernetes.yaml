# voxeld on Kubernetes: N server replicas behind one Service, sharing one PostgreSQL job store and one state volume,
# so any replica takes any job and a job whose replica dies resumes on another from its checkpoint; and a
# data-parallel training Job (c10d's env: WORLD_SIZE, RANK, MASTER_ADDR, MASTER_PORT). docs/cluster.md explains it.
#   kubectl apply -f docker/kubernetes.yaml     (after replacing every CHANGE-ME)
# The image is docker/Dockerfile's runtime stage, pushed to a registry the cluster pulls from (voxeld:latest here).
# The state volume must be ReadWriteMany (NFS, CephFS, EFS, ...): every replica writes job directories in it.
# An external PostgreSQL: drop the voxeld-postgres StatefulSet and Service and point the Secret's jobs-db at it.
# Checked by tests/contract/kubernetes.mjs against Kubernetes' own schemas (npm: kubernetes-models).
apiVersion: v1
kind: Secret
metadata:
  name: voxeld
type: Opaque
stringData:
  api-key: CHANGE-ME
  postgres-password: CHANGE-ME
  # libpq's URI; the password stays out of the command line (voxeld reads $VOXELD_JOBS_DB).
  jobs-db: postgresql://voxeld:CHANGE-ME@voxeld-postgres:5432/voxeld
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: voxeld-state
spec:
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 200Gi
---
apiVersion: v1
kind: Service
metadata:
  name: voxeld-postgres
spec:
  selector:
    app: voxeld-postgres
  ports:
    - name: postgres
      port: 5432
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: voxeld-postgres
spec:
  serviceName: voxeld-postgres
  replicas: 1
  selector:
    matchLabels:
      app: voxeld-postgres
  template:
    metadata:
      labels:
        app: voxeld-postgres
    spec:
      containers:
        - name: postgres
          image: postgres:15-bookworm
          env:
            - name: POSTGRES_USER
              value: voxeld
            - name: POSTGRES_DB
              value: voxeld
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef:
                  name: voxeld
                  key: postgres-password
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          ports:
            - containerPort: 5432
          readinessProbe:
            exec:
              command: [pg_isready, -U, voxeld, -d, voxeld]
            periodSeconds: 5
          volumeMounts:
            - name: data
              mountPath: /var/lib/postgresql/data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: voxeld
spec:
  replicas: 3
  selector:
    matchLabels:
      app: voxeld
  template:
    metadata:
      labels:
        app: voxeld
    spec:
      # SIGTERM: each running job checkpoints and goes back to the queue for another replica.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: voxeld
          image: voxeld:latest
          args:
            - serve
            - --host
            - 0.0.0.0
            - --port
            - "8080"
            - --state-dir
            - /var/lib/voxeld
            - --model-dir
            - /opt/voxeld/model/zoo
            - --data-root
            - /data/kitti
            - --max-jobs
            - "1"
            - --job-lease-seconds
            - "30"
          env:
            - name: VOXELD_JOBS_DB
              valueFrom:
                secretKeyRef:
                  name: voxeld
                  key: jobs-db
            - name: VOXELD_API_KEY
              valueFrom:
                secretKeyRef:
                  name: voxeld
                  key: api-key
            - name: VOXELD_REPLICA_ID
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          ports:
            - name: http
              containerPort: 8080
          startupProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 5
            failureThreshold: 24
          livenessProbe:
            httpGet:
              path: /health
              port: http
            periodSeconds: 10
          readinessProbe:
            httpGet:
              path: /ready
              port: http
            periodSeconds: 5
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
          volumeMounts:
            - name: state
              mountPath: /var/lib/voxeld
            - name: kitti
              mountPath: /data/kitti
              readOnly: true
      volumes:
        - name: state
          persistentVolumeClaim:
            claimName: voxeld-state
        - name: kitti
          persistentVolumeClaim:
            claimName: kitti
            readOnly: true
---
apiVersion: v1
kind: Service
metadata:
  name: voxeld
spec:
  selector:
    app: voxeld
  ports:
    - name: http
      port: 8080
      targetPort: http
---
# The ranks of a data-parallel training run find rank 0 through this headless Service (pod voxeld-train-0).
apiVersion: v1
kind: Service
metadata:
  name: voxeld-train
spec:
  clusterIP: None
  selector:
    job-name: voxeld-train
  ports:
    - name: rendezvous
      port: 29500
---
apiVersion: batch/v1
kind: Job
metadata:
  name: voxeld-train
spec:
  completionMode: Indexed
  completions: 2
  parallelism: 2
  backoffLimit: 0
  template:
    spec:
      subdomain: voxeld-train
      restartPolicy: Never
      securityContext:
        runAsUser: 10001
        fsGroup: 10001
      containers:
        - name: train
          image: voxeld:latest
          args:
            - train
            - --config
            - cpu_default_roi
            - --data
            - /data/kitti:train
            - --out
            - /var/lib/voxeld/runs/voxeld-train
            - --dist-timeout
            - "600"
          env:
            - name: WORLD_SIZE
              value: "2"
            - name: RANK
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: MASTER_ADDR
              value: voxeld-train-0.voxeld-train
            - name: MASTER_PORT
              value: "29500"
          ports:
            - containerPort: 29500
          volumeMounts:
            - name: state
              mountPath: /var/lib/voxeld
            - name: kitti
              mountPath: /data/kitti
              readOnly: true
      volumes:
        - name: state
          persistentVolumeClaim:
            claimName: voxeld-state
        - name: kitti
          persistentVolumeClaim:
            claimName: kitti
            readOnly: true
