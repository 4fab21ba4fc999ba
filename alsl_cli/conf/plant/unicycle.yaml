# @package _global_
# A kinematic unicycle: x = [px, py, theta] (the rear-axle point, m, and the heading, rad), u = [s, omega]
# (forward speed m/s, turn rate rad/s): x' = [s cos(theta), s sin(theta), omega], integrated with RK4.
# Scenario and task files stay position-based: a position reference lifts to x_d = [p_d; theta_d], theta_d the
# direction of p_d' (docs/THEORY.md §1).
plant:
  name: unicycle
  lookahead: 0.3   # l, m: the control point q = p + l [cos theta, sin theta], where the barriers and the nominal law look
# The plant's default floors: the start (the control point's LQR at the initial heading, in the world-frame error
# [p; theta]) is a singular form, and diagonal floors let learning make it indefinite; floors on P's eigenvalues
# keep it positive definite (measured, uav3, 8 seeds, banks of their own: alsl 2.43 m and 0 collisions against
# 2.96 m and 1 with diagonal floors, paired -0.53 [-1.08, -0.00]; docs/RESULTS.md §10)
critic:
  floor_form: eigen
