# @package _global_
# Validation task: the Vamvoudakis-Lewis 2010 benchmark, known optimum W* = [0.5, 0, 1] on [x1^2, x1 x2, x2^2].
defaults:
  - override /plant: vl2010
task:
  name: vl2010
  kind: validation
  state_low: [-1.0, -1.0]
  state_high: [1.0, 1.0]
cost: {name: vl2010, Q: 1.0, R: 1.0}
critic: {basis: error}
offline: {method: gauss_newton}
