"""The speed benchmarks that BENCHMARKS.md cites, one module per target, each run from the
repository root as ``python -m evaluation.speed.<name> [--help]``: ``core`` (read, project, fuse a
sweep), ``raycast`` (the simulator), ``dataset`` (the dataset builder), ``densifier``, ``lanes``
(the lane model and its replay) and ``loops`` (each loop-closure method's stages)."""
