# @package _global_
# Every scenario x the main methods, 5 seeds.
hydra:
  sweeper:
    params:
      scenario: uav3,crossing4,gauntlet,repeat_ab
      method: alsl,frozen,no_memory,reset,alsl_shielded,cbf_qp,nominal
      seed: range(0,5)
  sweep:
    dir: ${store.root}/multirun/sweep-scenarios/${now:%Y-%m-%d_%H-%M-%S}
