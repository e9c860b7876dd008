"""The package's version, in a leaf module that imports nothing of the package.

:mod:`ttavo_jax` re-exports it; modules inside the package read it from here, so that
no module imports the package's ``__init__`` (which imports them).
"""

from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("ttavo_jax")
except _metadata.PackageNotFoundError:  # running from a source tree, not installed
    __version__ = "0.1.0"
