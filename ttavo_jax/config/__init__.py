"""Input schemas: the validator kit, scenario and parameter files, and the defaults.

Every malformed input raises :class:`~ttavo_jax.config.kit.ConfigError`
(``<file>: <key>: <message>``); docs/files.md lists every key and check.
"""

from ttavo_jax.config.kit import ConfigError

__all__ = ["ConfigError"]
