apiVersion: v1
kind: Service
metadata:
  name: apbr-server
  labels:
    app.kubernetes.io/name: apbr-server
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: apbr-server
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
