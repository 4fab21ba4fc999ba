# alsl report run=<run dir>: figures, report.md and report.html under <store.root>/reports/<run name>/
# alsl report compare=<folder>: comparison.csv, comparison.md, report.html and figures of every run under it,
#   under <store.root>/reports/compare-<folder name>/
defaults:
  - common
  - _self_

run: null      # the online run folder, e.g. runs/online/uav3-alsl-s0
compare: null  # a folder of runs (a multirun dir, runs/online, ...): one comparison of every run found under it
sweep: null    # a multirun folder: every job aggregated into sweep.csv, sweep.md and strip plots
baseline: null  # compare: the method each other is paired against by seed (default alsl, else the first)
out: null      # output folder (default <store.root>/reports/<run name> or .../compare-<folder name>)

hydra:
  run:
    dir: ${store.root}/reports/.hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
