"""The pipeline: configs, builders, artifacts, the four stages and sweep jobs.

Configs (pydantic), builders from config to math objects, sealed HDF5 artifacts, the four stages, sweep jobs.
Imports `model` and `engine`, never `reports` or `cli` (tests/test_layers.py).
"""
