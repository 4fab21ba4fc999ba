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

tasks:
  switch: proximity     # proximity (with hysteresis) | schedule
  hysteresis: 0.3       # metres
  schedule: []          # [[t, obstacle], ...] with switch=schedule
run:
  name: ${scenario.name}-${method.name}-s${seed}
  record_every: 10      # steps between critic-weight records
  engine: numba         # numba (the compiled loop) | numpy (the reference implementation)
  chunk: 1000           # steps per engine call (granularity of step timing and Ctrl-C)

hydra:
  run:
    dir: ${store.root}/online/${run.name}
  sweep:
    dir: ${store.root}/multirun/online/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${run.name}
  job:
    chdir: false
