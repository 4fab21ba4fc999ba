# @package hydra.launcher
# A SLURM cluster through hydra-submitit-launcher (pip install -e '.[cluster]'):
#   alsl online-run -m sweep=methods hydra/launcher=slurm hydra.launcher.partition=<yours>
# Every key is hydra-submitit-launcher's submitit_slurm key; submitit_local takes the same job keys, so a sweep
# tried locally with hydra/launcher=submitit_local runs unchanged here.
defaults:
  - submitit_slurm

partition: ${oc.env:ALSL_SLURM_PARTITION,cpu}   # the queue
timeout_min: 60                                 # per job (a uav3 run takes seconds; offline tasks a few)
cpus_per_task: 1                                # the compiled loop is single-threaded
mem_gb: 4                                       # an online run peaks below 0.5 GiB
nodes: 1
tasks_per_node: 1
array_parallelism: 64                           # jobs of the array running at once
setup:                                          # shell lines before each job, e.g. the environment
  - export HDF5_USE_FILE_LOCKING=FALSE          # network file systems: see README, "Running on a cluster"
