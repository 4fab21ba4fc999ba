"""alsl: adaptive lifelong safe learning for tracking control.

The package map (each layer imports only the layers above it in this list; tests/test_layers.py enforces it):

model/       the math, numpy only: plants, reference, obstacles, barrier, basis, critic, actor, shield, selection,
             consolidation, metrics, stats, the learning parameters (params)
engine/      the loop: the step in numpy and compiled (kernel), training episodes and the online run (simulate),
             offline training (train)
pipeline/    configs (config, pydantic), builders from config to math (build), sealed HDF5 artifacts (artifacts),
             the four stages (stages), config differences (configdiff), sweep jobs (jobs), YAML and file-system
             guards (yaml_guard, fs_errors), the errors users see (errors)
reports/     what a person reads: the document model (document), the run, task, compare and sweep reports
cli/         the typer app (app) and one Hydra entry per stage (commands)
conf/        the Hydra configs, shipped as package data
"""

__version__ = "0.1.0"
