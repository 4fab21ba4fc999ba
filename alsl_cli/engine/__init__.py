"""The loop: the step over a leading batch axis (numpy) and compiled (numba), training episodes, the online
lifelong run. Imports `model` only (tests/test_layers.py)."""
