"""alsl: adaptive lifelong safe learning for tracking control.

The package map, one line per module. Each layer imports only the layers above it in this list
(tests/test_layers.py parses every import and enforces it); model/ and engine/ import no pydantic, Hydra, h5py,
matplotlib or rich.

model/                the math of the paper (docs/THEORY.md), numpy and scipy only
  plants              the plant contract and registry (PLANTS); x' = f(x) + g(x) u, Riccati for the LQR start
  reference           the position reference: a held natural cubic spline through timed waypoints
  shapes              obstacle shapes (SHAPES): safe set b, clearance, attributes, outline, kernel code
  obstacles           obstacles: a shape and a motion (static, drift_sine, waypoints), training perturbations
  barrier             the reciprocal barrier h = k c(delta) / max(b, eps) (Eq. 5) and its parameters
  basis               critic and actor bases (BASIS_KINDS): monomials, Jacobians, the barrier feature
  critic              the HJB residual (Eq. 14), its gradient, the normalised update law (Eq. 16), floors
  actor               the actor u_hat = W_u^T phi_u (Eq. 25), its residual (Eq. 26) and update (Eq. 28)
  shield              the CBF-QP safety filter (cbf_qp, alsl_shielded)
  divergence          Jensen-Shannon divergence between 1-D Gaussians: quadrature and table
  selection           relevance of past tasks and the selection of the most relevant (Eq. 17-20)
  consolidation       a task's memory (weight distribution, Fisher diagonal) and the EWC step (Eq. 21-22)
  metrics             clearances, tracking errors, control effort, HJB figures, forgetting (THEORY.md §13)
  stats               bootstrap intervals over seeds
  params              the learning settings the loop reads (LearningParams)
  identity            the digest of a user plant's code and of everything it reads (its identity, its compile key)
engine/               the loop over time
  state               events, run settings, time grids, the loop state and record buffers
  step                the actor-critic step in numpy, over a leading batch axis
  numpy_engine        the reference engine: the step with task detection, selection events, filter, divergence
  kernel              the same step compiled with numba; each helper names its numpy twin
  variants            the kernel a run compiles: a copy of kernel.py without the other plants' and controllers' code
  compiling           how the kernel compiles: numba's inliner without its quadratic copies, LLVM at -O1; numba's
                      cache optional (its errors degrade to no cache), cache folders others can write to refused
  numba_engine        the kernel's arguments as named tuples (pack) and the engine that calls it
  userplant           a user plant's numpy f and g rewritten and compiled for the kernel (cached), or why not
  episodes            training episodes of one task through an engine, checkpoint by checkpoint (THEORY.md §8)
  online              the online lifelong run: windows, selection, consolidation rules, the bank (THEORY.md §9-10)
  train               offline training of one task: episodes, Gauss-Newton, the Eq. 16 batch law
pipeline/             configs, artifacts and the four stages
  validation          field types, the strict base model, validate (one error line), config_hash
  config              the pydantic schema of every config group and its cross-field checks
  build               configs to math objects
  names               every file, folder, schema, dataset, attribute and marker name
  artifacts           sealed HDF5 artifacts: atomic writes, the one-writer lock, provenance, readers, inspect
  summary             the typed summary.json of a run (RunSummary) and of a bank (BankRecord)
  stages              offline-train, build-task-bank, online-run on validated configs
  jobs                the jobs of a Hydra sweep and how each ended
  configdiff          the config keys that make two runs different experiments
  yaml_guard          checks of every YAML file on the search path before Hydra reads it
  fs_errors           file-system errors as one line
  errors              the errors users see, each a subclass of a built-in
reports/              what a person reads
  document            the document model and its markdown, html and CSV renderers; the folder swap
  style               the figures' backend, colours, obstacle bodies and scene limits
  rundata             one online run read for its report (RunData)
  figures             the run report's figures (the paper's Fig. 1-3, timeline, clearance)
  blocks              document blocks several reports show (frozen-weight test, selections, labels)
  report              one online run's report.md and report.html
  task_report         one offline task's training report
  runs                finding online runs under a folder and grouping them by config
  table               the comparison table: means and bootstrap intervals over seeds, CSV, blocks
  compare_figures     the comparison's figures
  compare             report compare=<folder>
  sweep               report sweep=<multirun folder>
cli/                  the command line, a thin shell
  app                 the typer app (alsl, check-config, inspect, --help)
  commands/           one @hydra.main entry per stage and their shared plumbing
conf/                 the Hydra configs, shipped as package data
"""

__version__ = "0.1.0"
