# Tracking only, no safety: u = u_ff - K e. Shows the scenario is not trivial (it collides).
defaults:
  - _base
  - _self_

name: nominal
critic_rate: 0.0
actor_rate: 0.0
lam: 0.0
consolidation: none
controller: nominal
