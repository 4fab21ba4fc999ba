"""What a person reads: the document model, run data, figures, and the run, task, compare and sweep reports.
Imports `pipeline` and below, never `cli` (tests/test_layers.py)."""
