# The standard safe-control baseline: the nominal tracking controller u = u_ff - K e through a CBF-QP filter
# (b_q' >= -gamma b_q for every obstacle, safe sets inflated by cbf_margin), no learning.
defaults:
  - _base
  - _self_

name: cbf_qp
critic_rate: 0.0
actor_rate: 0.0
lam: 0.0
consolidation: none
controller: nominal
shield: true
