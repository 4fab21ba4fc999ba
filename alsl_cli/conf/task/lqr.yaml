# @package _global_
# Validation task: a linear plant; the critic must match the algebraic Riccati solution (e^T P e, cross terms doubled).
defaults:
  - override /plant: linear
task:
  name: lqr
  kind: validation
  state_low: null    # the error box sampled by gauss_newton; null: [-1, 1] per state of the plant
  state_high: null
cost: {name: lqr, Q: 1.0, R: 1.0}
critic: {basis: error}
offline: {method: gauss_newton}
