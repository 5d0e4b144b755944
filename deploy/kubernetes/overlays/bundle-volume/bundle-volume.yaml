apiVersion: apps/v1
kind: Deployment
metadata:
  name: artemis-planner
spec:
  template:
    spec:
      containers:
        - name: planner
          env:
            - name: ARTEMIS_BUNDLE
              value: /bundles/artemis-demo
          volumeMounts:
            - name: bundles
              mountPath: /bundles
              readOnly: true
      volumes:
        - name: bundles
          persistentVolumeClaim:
            claimName: artemis-bundles
            readOnly: true
