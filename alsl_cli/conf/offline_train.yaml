# alsl offline-train: train one task's critic and actor offline; writes <store.root>/offline/<task>/task.h5
defaults:
  - common
  - _self_
  - plant: planar_uav
  - cost: paper
  - task: task01

offline:
  method: episodes      # episodes (encounter tasks) | gauss_newton (validation tasks) | gradient (paper-literal)
  samples: 16           # B: episodes, or bootstrap resamples for gauss_newton / gradient
  states: 400           # sampled states for gauss_newton / gradient
  critic_rate: 1.0      # alpha_V of the episodes' online law
  actor_rate: 10.0      # alpha_u
  threshold: 1.0e-8     # delta_HJB: stop when E = 1/2 mean e_HJB^2 falls below
  early_stop: sensed    # episodes: sensed (stop at the threshold only once every episode has sensed its obstacle)
                        # | any (the threshold at any checkpoint, also t = 0 before the obstacle is in range)
  actor_threshold: 1.0e-7
  max_iterations: 200   # cap (gauss_newton evaluations / gradient iterations; episodes run 100 checkpoints)
  probe_states: 256     # states kept for the Fisher diagonal and forgetting metrics
  restarts: 20          # gauss_newton: random restarts while the fitted value is not positive (0 = off)
  engine: numba         # episodes: numba (compiled, one episode at a time) | numpy (batched reference)
  resume: false         # true: skip the task if its task.h5 is complete and was trained with this config (hash)
  overwrite: false      # true: replace a complete task.h5 trained with another config (else refused, exit 2;
                        # resume=true retrains such a task too: it brings the store up to this config)

hydra:
  run:
    dir: ${store.root}/logs/offline/${task.name}   # Hydra's log of a single run; the artifacts go to ${store.root}/offline/
  sweep:
    dir: ${store.root}/multirun/offline/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${alsl_job_folder:${hydra.job.num},${task.name}}   # 000-task01, ...: one folder per job
  job:
    chdir: false
  output_subdir: ${alsl_job_subdir:${hydra:mode}}   # .hydra/ in each sweep job's folder only
