# @package _global_
# The paper's cost (Section IV): Q = 1, R = 1.5 (scalars mean times the identity), barrier gain k = 1 in h = k / b,
# no Bellman-error extrapolation.
cost:
  name: paper
  Q: 1.0
  R: 1.5
barrier:
  gain: 1.0
critic:
  extrapolation:
    count: 0
