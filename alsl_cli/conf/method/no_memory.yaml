# Eq. 16 only: one critic carried across tasks, no selection, no consolidation.
defaults:
  - _base
  - _self_

name: no_memory
lam: 0.0
consolidation: none
