# @package _global_
# alsl's selection: M_sel in {1, 2, 3, 5} and the three weights of Eq. 17 on a small grid, 3 seeds on uav3.
hydra:
  sweeper:
    params:
      scenario: uav3
      method: alsl
      method.m_sel: 1,2,3,5
      selection.w_ac: 0.2,0.4,0.8
      selection.w_d: 0.0,0.3
      selection.w_c: 0.0,0.3
      seed: range(0,3)
  sweep:
    dir: ${store.root}/multirun/sweep-selection/${now:%Y-%m-%d_%H-%M-%S}
run:
  name: ${scenario.name}-${method.name}-m${method.m_sel}-ac${selection.w_ac}-d${selection.w_d}-c${selection.w_c}-s${seed}
