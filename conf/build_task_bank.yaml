# alsl build-task-bank: fit N(mu, Sigma) and the Fisher diagonal of each task; writes <store.root>/bank/<bank.name>/bank.h5
defaults:
  - common
  - _self_
  - bank: default

hydra:
  run:
    dir: ${store.root}/bank/${bank.name}
  sweep:
    dir: ${store.root}/multirun/bank/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${bank.name}
  job:
    chdir: false
