# Settings every stage shares. Stage configs (offline_train.yaml, online_run.yaml, ...) compose this first.
store:
  root: runs          # every artifact lives under this folder
seed: 0
max_steps: 100000000   # most time steps (horizon / dt) of a run or training episode, at most 1e8; each costs
                       # memory (a stage's arrays are also held to 4 GiB: docs/MODEL.md, Sizes and magnitudes)
progress: true        # rich progress bars (also off without a TTY)
allow_failed_jobs: false   # true: a -m sweep whose jobs failed, diverged or were interrupted still exits 0
basis:
  min_degree: 2       # monomials of the tracking error e, degree min..max
  max_degree: 2
critic:
  basis: error_barrier  # error_barrier (default) | poly_relpos (paper-literal) | error (no barrier feature)
  init: lqr             # lqr | zeros | given
  init_weights: null    # with init=given
  init_barrier: 1.0     # starting weight of the barrier feature (init=lqr)
  norm_power: 2.0       # k in sigma / (1 + sigma^T sigma)^k ; the paper's literal Eq. 16 is 1 (at most 10)
  floor_error: 0.5      # projection floor on the diagonal error weights (null: off)
  floor_barrier: 1.0    # projection floor on the barrier weight (null: off)
  floor_form: diagonal  # diagonal (floor_error on each diagonal error weight) | eigen (on the smallest eigenvalue
                        # of the quadratic error weights' matrix P: keeps P positive definite)
  reset_per_task: false
  frame: world          # world | encounter (error monomials rotated into each task's approach direction)
  extrapolation:
    count: 0            # Bellman-error extrapolation states per step (at most 256)
    spread_error: 0.5
    spread_position: 1.0
    ahead: 0.0          # s: extrapolation states on the reference up to `ahead` later (the coming encounter)
barrier:
  gain: 1.0             # k in h = k / b
  eps: 0.05             # h = k / max(b, eps) stays finite
  sense_on: 1.5         # metres of clearance below which the barrier is fully on
  sense_off: 3.0        # ... and above which it is off (smooth step between)
  box_p: 8.0            # superellipse exponent of the inflated box (2 to 64)
  continuation: clamp   # below b = eps: clamp (h = k / eps, no gradient) | linear (h's tangent continued: C1, a
                        # gradient down to contact and inside; the double integrator's plant file sets it)
control:
  max: 5.0              # saturation of the learned control u_hat (norm)
  feedforward: true     # u = u_ff + u_hat with u_ff = g(x_d)^+ (x_d' - f(x_d)); false is paper-literal

hydra:
  callbacks:
    alsl_sweep:          # counts how a -m sweep's jobs ended, so the command's exit status tells the truth
      _target_: alsl_cli.cli.commands.SweepWatch
  hydra_logging:
    root:
      level: WARNING     # Hydra's own "Launching N jobs" / "#k : overrides" lines: each job prints one line itself
  job_logging:
    handlers:
      console:
        level: WARNING   # the log file keeps INFO; the console shows each stage's own one-line messages
