# The headless Service of the StatefulSet: no virtual IP, one DNS record per ready pod
# (adaspace-N.adaspace.NAMESPACE.svc, a stable name per replica, which session-affine
# routing needs), and adaspace.NAMESPACE.svc resolving to every ready replica.
apiVersion: v1
kind: Service
metadata:
  name: adaspace
  labels:
    app.kubernetes.io/name: adaspace
    app.kubernetes.io/component: server
spec:
  clusterIP: None
  selector:
    app.kubernetes.io/name: adaspace
    app.kubernetes.io/component: server
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      appProtocol: grpc
    - name: metrics
      port: 9464
      targetPort: metrics
      appProtocol: http
