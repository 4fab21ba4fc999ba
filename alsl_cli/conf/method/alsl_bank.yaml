# Control: alsl with bank-only memory: Eq. 17 selects among the offline bank; finished online tasks are not recalled.
defaults:
  - _base
  - _self_

name: alsl_bank
pool: offline
