# This paper: Eq. 16 plus consolidation toward the M_sel selected tasks (Eq. 17-22).
name: alsl
critic_rate: 1.0     # alpha_V (the paper's 1e-3 is for its own normalisation; SPEC §5)
actor_rate: 10.0     # alpha_u
lam: 0.1             # lambda of the consolidation term
m_sel: 2             # M_sel
consolidation: selected
semi_implicit: true
hjb_threshold: 0.1   # delta_{i,HJB}
