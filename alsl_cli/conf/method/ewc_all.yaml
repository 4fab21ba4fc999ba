# EWC over every previous task (the paper's ref. [16]): consolidation toward all bank tasks, collapsed to O(d)
# per step (A = lam sum_j F_j, c = lam sum_j F_j W_j precomputed at each task's selection point).
defaults:
  - _base
  - _self_

name: ewc_all
consolidation: all
