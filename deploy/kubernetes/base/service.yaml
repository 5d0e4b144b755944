apiVersion: v1
kind: Service
metadata:
  name: artemis-planner
  labels:
    app.kubernetes.io/name: artemis-planner
    app.kubernetes.io/component: planner
spec:
  type: ClusterIP
  selector:
    app.kubernetes.io/name: artemis-planner
  ports:
    - name: http
      port: 80
      targetPort: http
      protocol: TCP
