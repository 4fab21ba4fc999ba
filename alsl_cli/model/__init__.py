"""The math of the paper (docs/THEORY.md), numpy and scipy only.

Plants, reference, shapes, obstacles, barrier, basis, critic, actor, shield, selection, consolidation, metrics
and the parameter dataclasses. numpy (and numba) only: nothing here imports
pydantic, Hydra, h5py, matplotlib, rich or any layer above (tests/test_layers.py).
"""
