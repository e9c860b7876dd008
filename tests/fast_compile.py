"""The XLA flags of the test run (tests/conftest.py sets them in this process, and
every ``ttavo`` subprocess a test starts passes them on).

Compile fast, run slower: the suite's kernels are small and run briefly, so XLA's
code generation costs more than the code saves. Measured on one core, the tta-vo
rollout of the paper scenario (batch 2, float32) compiles in 3.4 s instead of 14.4 s
and runs 1,000 steps in 0.29 s instead of 0.08 s; rh-search's in 3.2 s instead of
26.2 s, running in 24 s instead of 4.7 s. The flags: XLA's legacy elemental emitters
instead of its MLIR fusion emitters, and LLVM at -O0 without its expensive passes.
They change no result bit there (the same d_bd,min bits), FMA contraction being off
anyway (--xla_cpu_max_isa=AVX); every comparison in the suite runs under the same
flags, in this process and in the subprocesses.
``TTAVO_TEST_OPTIMIZED=1`` runs the suite with the production flags.
"""

from __future__ import annotations

import os

# The ttavo command's own flag (runtime.deterministic_cpu).
DETERMINISTIC = "--xla_cpu_max_isa=AVX"
FAST = (
    ()
    if os.environ.get("TTAVO_TEST_OPTIMIZED") == "1"
    else (
        "--xla_cpu_use_fusion_emitters=false",
        "--xla_backend_optimization_level=0",
        "--xla_llvm_disable_expensive_passes=true",
    )
)


def xla_flags(*extra: str) -> str:
    """XLA_FLAGS for a test subprocess: ``extra``, the fast-compile flags, no FMA."""
    return " ".join((*extra, *FAST, DETERMINISTIC))
