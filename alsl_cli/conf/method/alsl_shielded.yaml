# alsl's learned control through the same CBF-QP filter: safety by construction, performance from learning.
defaults:
  - _base
  - _self_

name: alsl_shielded
shield: true
