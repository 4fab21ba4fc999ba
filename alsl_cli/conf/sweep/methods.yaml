# @package _global_
# Every method x 5 seeds on uav3 (seeds >= 1 perturb the initial state and the obstacles' clocks and phases):
#   alsl online-run -m sweep=methods hydra/launcher=joblib        (make sweep)
hydra:
  sweeper:
    params:
      scenario: uav3
      method: alsl,alsl_shielded,frozen,no_memory,reset,ewc_all,ewc_random,ewc_exact,ewc_other,alsl_bank,cbf_qp,nominal
      seed: range(0,5)
  sweep:
    dir: ${store.root}/multirun/sweep-methods/${now:%Y-%m-%d_%H-%M-%S}
