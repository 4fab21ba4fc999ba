# A planar point mass with quadratic drag: x = [px, py, vx, vy], u = acceleration, x' = [v; -drag |v| v + u].
# Scenario and task files stay position-based: a position reference lifts to x_d = [p_d; p_d'] (SPEC §10).
name: double_integrator
drag: 0.3        # c, 1/m: quadratic drag -c |v| v
lookahead: 0.5   # tau, s: the critic's barrier looks at (p - z) + tau (v - z') (SPEC §10)
