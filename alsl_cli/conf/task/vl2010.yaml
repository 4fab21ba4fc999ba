# @package _global_
# Validation task: the Vamvoudakis-Lewis 2010 benchmark, known optimum W* = [0.5, 0, 1] on [x1^2, x1 x2, x2^2].
defaults:
  - override /plant: vl2010
task:
  name: vl2010
  kind: validation
  state_low: null    # the error box sampled by gauss_newton; null: [-1, 1] per state of the plant
  state_high: null
cost: {name: vl2010, Q: 1.0, R: 1.0}
critic: {basis: error}
offline: {method: gauss_newton}
