# Control: consolidation toward M_sel random tasks of the other kind (dynamic <-> static, seeded): memory that is
# wrong on purpose. ewc_exact better than ewc_other means the gain is memory.
name: ewc_other
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: other
semi_implicit: true
hjb_threshold: 0.1
