"""The math of the paper (SPEC §2-§8): plants, reference, obstacles, barrier, basis, critic, actor, shield,
selection, consolidation, metrics and the parameter dataclasses. numpy (and numba) only: nothing here imports
pydantic, Hydra, h5py, matplotlib, rich or any layer above (tests/test_layers.py).
"""
