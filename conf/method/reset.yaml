# @package _global_
# The critic restarts from its initial weights at every task, no memory: what memory must beat.
method:
  name: reset
  critic_rate: 1.0
  actor_rate: 10.0
  lam: 0.0
  m_sel: 2
  consolidation: none
  semi_implicit: true
  hjb_threshold: 0.1
critic:
  reset_per_task: true
