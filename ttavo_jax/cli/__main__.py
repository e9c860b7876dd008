"""``python -m ttavo_jax.cli`` is the ``ttavo`` command."""

import sys

from ttavo_jax.cli.main import main

sys.exit(main())
