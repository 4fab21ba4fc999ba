# @package _global_
# The critic restarts from its initial weights at every task, no memory: what memory must beat.
defaults:
  - _base@method
  - _self_

method:
  name: reset
  lam: 0.0
  consolidation: none
critic:
  reset_per_task: true
