# Eq. 17-20 as written: the three terms on the probe states, each candidate valued with the current task's
# features, no covariance floor.
name: paper
variant: paper
w_ac: 0.4
w_d: 0.3
w_c: 0.3
fairness: eq20        # N_i: eq20 (Eq. 19-20's count of selections before task i) | eq19 (i(i-1)/2 as printed)
                      # | run (the selections this run counted: F_c = (S_j / N)^2 can reach 1)
cov_floor: 0.0        # added to each weight covariance before JS (0 = paper)
probe: 0.5            # seconds of plain learning at a task start before selecting
window: 2.0           # seconds of the sliding window of the running distribution
nodes: 32             # Gauss-Hermite nodes for JS (js=quadrature)
js: table             # table (tabulated Gauss-Hermite JS, 2.5e-8 accurate) | quadrature (direct, `nodes`)
states: 50            # recent states the value terms are averaged over
ahead: 2.0            # (calibrated only)
spread: 0.0           # (calibrated only)
max_cost: null        # consolidate a selected task only if its J is at most this
normalise: false      # (calibrated only)
