# alsl's learned control through the same CBF-QP filter: safety by construction, performance from learning.
name: alsl_shielded
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: selected
semi_implicit: true
hjb_threshold: 0.1
controller: learned
shield: true
cbf_gamma: 2.0
cbf_margin: 0.1
