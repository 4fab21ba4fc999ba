# Eq. 16 only: one critic carried across tasks, no selection, no consolidation.
name: no_memory
critic_rate: 1.0
actor_rate: 10.0
lam: 0.0
m_sel: 2
consolidation: none
semi_implicit: true
hjb_threshold: 0.1
