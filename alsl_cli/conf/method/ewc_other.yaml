# Control: consolidation toward M_sel random tasks of the other kind (dynamic <-> static, seeded): memory that is
# wrong on purpose. ewc_exact better than ewc_other means the gain is memory.
defaults:
  - _base
  - _self_

name: ewc_other
consolidation: other
