"""``python -m ttavo_jax.cli`` is the ``ttavo`` command."""

from ttavo_jax.cli.launch import ttavo

ttavo()
