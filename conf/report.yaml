# alsl report run=<run dir>: figures and report.md under <store.root>/reports/<run name>/
defaults:
  - common
  - _self_

run: null    # the online run folder, e.g. runs/online/uav3-alsl-s0
compare: null  # a folder of runs (e.g. a multirun dir): one comparison of every run's summary.json and run.h5
out: null    # output folder (default <store.root>/reports/<run name>)

hydra:
  run:
    dir: ${store.root}/reports/.hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
