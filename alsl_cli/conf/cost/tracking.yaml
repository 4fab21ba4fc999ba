# @package _global_
# A tracking-first cost (docs/RESULTS.md §1, §3): a stiffer error weight, a weaker barrier (k = 0.3) and Bellman-error
# extrapolation over 8 states around the current one (spreads from critic.extrapolation).
cost:
  name: tracking
  Q: 20.0
  R: 1.5
barrier:
  gain: 0.3
critic:
  extrapolation:
    count: 8
