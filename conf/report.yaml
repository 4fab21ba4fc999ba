# alsl report run=<run dir>: figures, report.md and report.html under <store.root>/reports/<run name>/
# alsl report compare=<folder>: comparison.csv, comparison.md, report.html and figures of every run under it,
#   under <store.root>/reports/compare-<folder name>/
# alsl report sweep=<multirun folder>: sweep.csv, sweep.md, report.html and a box/strip plot per metric, one row
#   per (scenario, method, values of the overrides that differ between jobs), failed/unfinished jobs listed,
#   under <store.root>/reports/sweep-<folder name>/
# Give exactly one of run=, compare=, sweep=.
defaults:
  - common
  - _self_

run: null      # the online run folder, e.g. runs/online/uav3-alsl-s0
compare: null  # a folder of runs (a multirun dir, runs/online, ...): one comparison of every run found under it
sweep_dir: null  # `alsl report sweep=<dir>`: a multirun folder: every job aggregated into sweep.csv, sweep.md and strip plots
baseline: null  # compare: the method each other is paired against by seed (default alsl, else the first)
out: null      # output folder (default <store.root>/reports/<run name>, .../compare-<folder name> or .../sweep-<folder name>)

hydra:
  run:
    dir: ${store.root}/reports/.hydra/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
