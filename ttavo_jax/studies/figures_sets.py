"""``python -m ttavo_jax.studies.figures_sets``: as docs/results/imazu.md records it.

Kept so that command still runs; the code is :mod:`ttavo_jax.studies.sweep.set_figures`.
"""

from ttavo_jax.studies.sweep.set_figures import main

if __name__ == "__main__":
    raise SystemExit(main())
