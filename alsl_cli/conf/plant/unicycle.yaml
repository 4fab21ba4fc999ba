# A kinematic unicycle: x = [px, py, theta] (the rear-axle point, m, and the heading, rad), u = [s, omega]
# (forward speed m/s, turn rate rad/s): x' = [s cos(theta), s sin(theta), omega], integrated with RK4.
# Scenario and task files stay position-based: a position reference lifts to x_d = [p_d; theta_d], theta_d the
# direction of p_d' (SPEC §10).
name: unicycle
lookahead: 0.3   # l, m: the control point q = p + l [cos theta, sin theta], where the barriers and the nominal law look
