# vouch montecarlo as a Kubernetes Indexed Job: one shard per completion index, each into its
# own folder of a shared volume (a ReadWriteMany PersistentVolumeClaim named vouch-results).
# completions = N shards; keep "/8" in the command equal to it. When the Job has completed:
#   kubectl run vouch-merge --rm -i --restart=Never --image=vouch:latest \
#     --overrides='{"spec":{"volumes":[{"name":"r","persistentVolumeClaim":{"claimName":"vouch-results"}}],"containers":[{"name":"m","image":"vouch:latest","command":["sh","-c","vouch montecarlo merge /results/shard-* --out /results/merged"],"volumeMounts":[{"name":"r","mountPath":"/results"}]}]}}'
# The image is one with the vouch binary and Debian's OpenCV runtime (see README, Monte Carlo
# beyond one machine).
apiVersion: batch/v1
kind: Job
metadata:
  name: vouch-montecarlo
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 3
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: vouch:latest
          command:
            - sh
            - -c
            - vouch montecarlo --flights 420 --shard "${JOB_COMPLETION_INDEX}/8" --jobs 2 --out "/results/shard-${JOB_COMPLETION_INDEX}"
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: vouch-results
