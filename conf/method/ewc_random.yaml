# Consolidation toward M_sel bank tasks drawn at random (seeded): shows whether the selection of Eq. 17 matters.
name: ewc_random
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: random
semi_implicit: true
hjb_threshold: 0.1
