"""The benchmarks' default sizes, in a leaf module without JAX: the ``ttavo bench``
parser shows them without importing JAX (docs/commands.md)."""

DEFAULT_BATCHES = (1, 64, 1024, 4096)
DEFAULT_STEPS = 300  # K: 30 s at Δt = 0.1 s
DEFAULT_CAPACITY = 128  # compaction slots (docs/design.md, "Cost of one planner step")
DEFAULT_SEED = 0
NUMPY_SCENARIOS = 16  # NumPy baseline runs: timed, and the planner-step states
PROFILE_BATCH = 1024
