"""The loop: the step over a leading batch axis (numpy) and compiled (numba), training episodes, the online run.

state         the events, the run's settings, the time grids, the loop state and the record buffers
step          the actor-critic step in numpy (Eq. 14-16, 21-22, 25-28) and what feeds it
numpy_engine  the reference engine: the step with task detection, selection event, CBF-QP filter, divergence
kernel        the same step compiled with numba; every helper names its numpy twin (tests/test_twins.py)
variants      the kernel a run compiles: a copy of kernel.py without the other plants' and controllers' branches
compiling     how the kernel compiles: numba's inliner without its quadratic copies, LLVM at -O1
numba_engine  the kernel's arguments as named tuples (`pack`) and the engine that calls it
userplant     a user plant's numpy f and g compiled for the kernel, or one line saying why not
episodes      training episodes: B episodes of one task through an engine, checkpoint by checkpoint (THEORY.md §8)
online        the online lifelong run: events, the bank, selection and consolidation (THEORY.md §9-10)
train         offline training of one task: episodes, Gauss-Newton, the Eq. 16 batch law

Imports `model` only (tests/test_layers.py).
"""
