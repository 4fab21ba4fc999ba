# Tracking only, no safety: u = u_ff - K e. Shows the scenario is not trivial (it collides).
name: nominal
critic_rate: 0.0
actor_rate: 0.0
lam: 0.0
m_sel: 2
consolidation: none
semi_implicit: true
hjb_threshold: 0.1
controller: nominal
nominal_gain: 2.0
shield: false
