# alsl report run=<run dir>: figures, report.md and report.html under <store.root>/reports/<run name>/
# alsl report compare=<folder>: comparison.csv, comparison.md, report.html and figures of every run under it,
#   under <store.root>/reports/compare-<folder name>/
# alsl report sweep=<multirun folder>: sweep.csv, sweep.md, report.html and a box/strip plot per metric, one row
#   per (scenario, method, values of the overrides that differ between jobs), failed/unfinished jobs listed,
#   under <store.root>/reports/sweep-<folder name>/
# Give exactly one of run=, compare=, sweep=.
# A report writes nothing but its output folder (built beside it and put in place as a whole), so it runs on a
# read-only store with a writable out=: no .hydra/ record, a log to the console only, and a Hydra job folder
# that already exists (the folder it is started in, which is not written to).
defaults:
  - common
  - override hydra/job_logging: stdout
  - _self_

run: null      # the online run folder, e.g. runs/online/uav3-alsl-s0
compare: null  # a folder of runs (a multirun dir, runs/online, ...): one comparison of every run found under it
sweep_dir: null  # `alsl report sweep=<dir>`: a multirun folder: every job aggregated into sweep.csv, sweep.md and strip plots
baseline: null  # compare: the method each other is paired against by seed (default alsl, else the first)
out: null      # output folder (default <store>/reports/<run name>, .../compare-<folder name> or .../sweep-<folder name>;
               # <store>: store.root when given, else the store the source lives in, the folder above its online/ or multirun/)

hydra:
  output_subdir: null
  run:
    dir: ${hydra:runtime.cwd}
  sweep:   # with -m, Hydra's sweeper still records multirun.yaml (and each job's error, if any) here
    dir: ${store.root}/reports/.multirun/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
  job_logging:
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
