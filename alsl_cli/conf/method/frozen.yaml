# Not learning: the critic and the actor stay at their start (critic.init, the LQR solution by default), never
# updated; the same barrier, feedforward and saturation as alsl. What learning must beat (issue 15).
defaults:
  - _base
  - _self_

name: frozen
critic_rate: 0.0
actor_rate: 0.0
lam: 0.0
consolidation: none
