# @package _global_
# The consolidation weight lambda of alsl (Eq. 22) on a grid, 5 seeds on uav3.
hydra:
  sweeper:
    params:
      scenario: uav3
      method: alsl
      method.lam: 0.0,0.01,0.03,0.1,0.3,1.0,10.0
      seed: range(0,5)
  sweep:
    dir: ${store.root}/multirun/sweep-lambda/${now:%Y-%m-%d_%H-%M-%S}
run:
  name: ${scenario.name}-${method.name}-lam${method.lam}-s${seed}
