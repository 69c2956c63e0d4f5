# One local process per job through submitit (for trying the cluster path on one machine).
kind: submitit_local
members_per_job: 1
timeout_min: 60
