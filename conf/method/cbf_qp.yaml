# The standard safe-control baseline: the nominal tracking controller u = u_ff - K e through a CBF-QP filter
# (b_q' >= -gamma b_q for every obstacle, safe sets inflated by cbf_margin), no learning.
name: cbf_qp
critic_rate: 0.0
actor_rate: 0.0
lam: 0.0
m_sel: 2
consolidation: none
semi_implicit: true
hjb_threshold: 0.1
controller: nominal
nominal_gain: 2.0
shield: true
cbf_gamma: 2.0
cbf_margin: 0.1
