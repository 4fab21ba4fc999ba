# Eq. 17's three terms and weights, calibrated (docs/THEORY.md §9): each candidate valued with its own obstacle's barrier,
# the value terms on the predicted encounter states (the reference `ahead` seconds on, the current obstacle moving
# at its current velocity) instead of the probe states, and the weight covariances floored.
defaults:
  - paper
  - _self_

name: calibrated
variant: calibrated
cov_floor: 0.1
ahead: 2.0
normalise: false
