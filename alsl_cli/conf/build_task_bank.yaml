# alsl build-task-bank: fit N(mu, Sigma) and the Fisher diagonal of each task; writes <store.root>/bank/<bank.name>/bank.h5
defaults:
  - common
  - _self_
  - bank: default

hydra:
  run:
    dir: ${store.root}/logs/bank/${bank.name}   # Hydra's log of a single run; the artifacts go to ${store.root}/bank/
  sweep:
    dir: ${store.root}/multirun/bank/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${alsl_job_folder:${hydra.job.num},${bank.name}}   # one folder per job
  job:
    chdir: false
  output_subdir: ${alsl_job_subdir:${hydra:mode}}   # .hydra/ in each sweep job's folder only
