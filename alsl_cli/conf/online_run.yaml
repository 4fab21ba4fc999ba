# alsl online-run: run the vehicle through a scenario; writes <store.root>/online/<run.name>/{run.h5,summary.json}
defaults:
  - common
  - _self_
  - plant: planar_uav
  - cost: paper
  - scenario: uav3
  - method: alsl
  - selection: calibrated
  - bank: default
  - sweep: null          # sweep=methods|lambda|selection|scenarios|smoke with -m: a preset's sweeper params

scenario:
  randomize:            # what a seed >= 1 perturbs; seed 0 runs the scenario file as written (the paper's figure)
    enabled: true
    x0: 0.2             # std (m) of the initial-state offset
    time_shift: [-0.5, 0.5]   # s: each moving obstacle's clock, uniform (its encounter comes earlier or later)
    phase: [-0.2, 0.2]  # rad added to a drift_sine's phase
    speed_scale: [0.9, 1.1]
    position_jitter: 0.0   # std (m) of every obstacle's position offset (static ones too)
tasks:
  switch: proximity     # proximity (with hysteresis) | schedule
  hysteresis: 0.3       # metres
  schedule: []          # [[t, obstacle], ...] with switch=schedule
run:
  name: ${scenario.name}-${method.name}-s${seed}
  record_every: 10      # steps between critic-weight records
  diverge_error: 1000.0 # metres of tracking error that stop a run as diverged (NaN or Inf in state or weights always do)
  diverge_weight: 1.0e6 # largest critic weight magnitude |W_i| before a run stops as diverged
  engine: numba         # numba (the compiled loop) | numpy (the reference implementation)
  chunk: 1000           # steps per engine call (granularity of step timing and Ctrl-C)
  overwrite: false      # true: replace a complete run of another config in the run's folder (else refused, exit 2)
  fail_on_collision: false   # true: a complete run that touched an obstacle exits 1 (in a sweep: counted as collided)

hydra:
  run:
    dir: ${store.root}/logs/online/${run.name}   # Hydra's log of a single run; the artifacts go to ${store.root}/online/
  sweep:
    dir: ${store.root}/multirun/online/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${alsl_job_folder:${hydra.job.num},${run.name}}   # 000-uav3-alsl-s0, ...: each job's run is written here
  job:
    chdir: false
  output_subdir: ${alsl_job_subdir:${hydra:mode}}   # .hydra/ in each sweep job's folder only
