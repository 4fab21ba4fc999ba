# @package _global_
# A planar point mass with quadratic drag: x = [px, py, vx, vy], u = acceleration, x' = [v; -drag |v| v + u].
# Scenario and task files stay position-based: a position reference lifts to x_d = [p_d; p_d'] (docs/THEORY.md §1).
plant:
  name: double_integrator
  drag: 0.3        # c, 1/m: quadratic drag -c |v| v
  lookahead: 0.5   # tau, s: the critic's barrier looks at (p - z) + tau (v - z') (docs/THEORY.md §2)
# The plant's default barrier: the look-ahead point reaches b = eps while the vehicle is still ~0.6 m away, where
# a clamped barrier has no gradient left (measured: 1739 collision steps on crossing4, seed 0); the linear
# continuation keeps pushing (0 collisions in 9 of 9 uav3/crossing4/gauntlet runs of alsl, docs/RESULTS.md)
barrier:
  continuation: linear
