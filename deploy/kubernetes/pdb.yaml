# At most one replica down for voluntary disruptions (node drains, upgrades): the
# sessions of a pod being evicted are unreachable until it is back (or drained to
# another replica), so never two at once.
apiVersion: policy/v1
kind: PodDisruptionBudget
metadata:
  name: adaspace
  labels:
    app.kubernetes.io/name: adaspace
spec:
  maxUnavailable: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: adaspace
      app.kubernetes.io/component: server
