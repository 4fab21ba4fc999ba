# @package _global_
# A small sweep for the tests (make sweep-smoke): 2 methods x 2 seeds, 2 s of uav3 at dt = 5 ms.
hydra:
  sweeper:
    params:
      scenario: uav3
      method: alsl,frozen
      seed: 0,1
  sweep:
    dir: ${store.root}/multirun/sweep-smoke
scenario:
  horizon: 2.0
  dt: 0.005
