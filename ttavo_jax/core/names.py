"""The names of the static options (docs/files.md), in a leaf module without JAX, so
that the command-line parser (choices, ``--help``, ``--version``) starts without
importing JAX. :mod:`ttavo_jax.core.types` re-exports them."""

HEADING_SIDES = ("starboard", "both")
ENVELOPE_MODES = ("sampled", "exact")
RISK_SCREENINGS = ("center", "domain")
EMERGENCIES = ("stop", "max-clearance")
TETHER_CONSTRAINTS = ("hard", "soft")
MODELS = ("kinematic", "first-order", "3dof")  # USV models (docs/method.md §7)
