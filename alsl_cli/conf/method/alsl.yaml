# This paper: Eq. 16 plus consolidation toward the M_sel selected tasks (Eq. 17-22).
defaults:
  - _base
  - _self_

name: alsl
