# EWC over every previous task (the paper's ref. [16]): consolidation toward all bank tasks, collapsed to O(d)
# per step (A = lam sum_j F_j, c = lam sum_j F_j W_j precomputed at each task's selection point).
name: ewc_all
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: all
semi_implicit: true
hjb_threshold: 0.1
