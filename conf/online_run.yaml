# alsl online-run: run the vehicle through a scenario; writes <store.root>/online/<run.name>/{run.h5,summary.json}
defaults:
  - common
  - _self_
  - plant: planar_uav
  - cost: paper
  - scenario: uav3
  - method: alsl
  - bank: default

selection:
  variant: paper        # Eq. 17 as written
  w_ac: 0.4
  w_d: 0.3
  w_c: 0.3
  cov_floor: 0.0        # added to each weight covariance before JS (0 = paper)
  probe: 0.5            # seconds of plain learning at a task start before selecting
  window: 2.0           # seconds of the sliding window of the running distribution
  nodes: 32             # Gauss-Hermite nodes for JS (js=quadrature)
  js: table             # table (tabulated Gauss-Hermite JS, 2.5e-8 accurate) | quadrature (direct, `nodes`)
  states: 50            # recent states the value terms are averaged over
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
