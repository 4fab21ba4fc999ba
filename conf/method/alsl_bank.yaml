# Control: alsl with bank-only memory: Eq. 17 selects among the offline bank; finished online tasks are not recalled.
name: alsl_bank
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: selected
pool: offline
semi_implicit: true
hjb_threshold: 0.1
