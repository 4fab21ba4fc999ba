# Consolidation toward M_sel bank tasks drawn at random (seeded): shows whether the selection of Eq. 17 matters.
defaults:
  - _base
  - _self_

name: ewc_random
consolidation: random
