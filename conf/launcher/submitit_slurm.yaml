# One SLURM job per `members_per_job` sweep members through submitit. Set the partition and
# resources for your cluster, e.g.
#   mipriv sweep ant --eps 0.001,0.01,0.1,0.3 launcher=submitit_slurm launcher.partition=gpu \
#       launcher.gpus_per_node=1 launcher.members_per_job=5
# Rerun the same command (same hydra.sweep.dir) to resume unfinished members; `--force` first
# if a member is still marked running by a job that is gone.
kind: submitit_slurm
members_per_job: 1
timeout_min: 240
cpus_per_task: 8
gpus_per_node: 1
mem_gb: 32
partition: null
