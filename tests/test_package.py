"""Importing the package changes no global state (environment, JAX config)."""

from __future__ import annotations

import json
import subprocess
import sys

PROBE = r"""
import json, os, sys
import jax

def snapshot():
    config = {}
    for name in sorted(jax.config.values):
        try:
            config[name] = repr(getattr(jax.config, name))
        except Exception as err:  # some holders cannot be read outside a context
            config[name] = type(err).__name__
    return dict(os.environ), config

env0, config0 = snapshot()
import ttavo_jax, ttavo_jax.config.kit, ttavo_jax.config.scenario
import ttavo_jax.config.params, ttavo_jax.io.atomic, ttavo_jax.io.trajectory
import ttavo_jax.sim.build, ttavo_jax.sim.spec
env1, config1 = snapshot()
print(json.dumps({
    "env": sorted(k for k in env0.keys() | env1.keys() if env0.get(k) != env1.get(k)),
    "config": sorted(k for k in config0 if config0[k] != config1.get(k)),
}))
"""


def test_import_changes_no_environment_and_no_jax_config():
    env = {k: v for k, v in __import__("os").environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", PROBE],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    changed = json.loads(out.stdout.strip().splitlines()[-1])
    assert changed == {"env": [], "config": []}


NO_JAX_PROBE = r"""
import contextlib, io, sys
from ttavo_jax.cli.main import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    codes = [main(["--version"]), main(["bench", "--help"]), main(["sweep", "--help"])]
print(codes, "ttavo" in out.getvalue(), sorted(m for m in sys.modules if m == "jax"))
"""


def test_version_and_help_start_without_jax():
    """``ttavo --version`` and every ``--help`` build the whole parser tree, and
    import JAX for none of it (the name lists live in JAX-free leaf modules)."""
    proc = subprocess.run(
        [sys.executable, "-c", NO_JAX_PROBE], capture_output=True, text=True, check=True
    )
    assert proc.stdout.split("\n")[0] == "[0, 0, 0] True []", proc.stdout
