# Control: consolidation toward the earlier occurrences of the same task (same family; the M_sel most recent),
# none while there is none. An oracle selection: the most memory can give.
defaults:
  - _base
  - _self_

name: ewc_exact
consolidation: exact
