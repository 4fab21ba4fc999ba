# Control: consolidation toward the earlier occurrences of the same task (same family; the M_sel most recent),
# none while there is none. An oracle selection: the most memory can give.
name: ewc_exact
critic_rate: 1.0
actor_rate: 10.0
lam: 0.1
m_sel: 2
consolidation: exact
semi_implicit: true
hjb_threshold: 0.1
