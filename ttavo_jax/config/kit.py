"""The validator kit: one error type and the checks every input file uses.

Scenario, sweep, tune and parameter files, and the command line, are all checked with
these functions. Each takes the file name (``file``, used only in messages), the key
path (``key``, e.g. ``"generator.length[1]"``) and the raw value as :mod:`tomllib`
returns it, and either returns the normalised value or raises :class:`ConfigError`,
whose ``str`` is one line ``<file>: <key>: <message>`` (docs/files.md).
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

# Longest run accepted (steps K = round(duration/dt)): far above any study here (the
# paper's 250 s at 0.1 s is 2,500 steps) and far below int32 overflow.
MAX_STEPS = 10**7
UINT32_LIMIT = 2**32


class ConfigError(ValueError):
    """A malformed input: a file's key, a command-line option, an override.

    ``str(err)`` is one line, ``<file>: <key>: <message>``.

    Attributes:
        file: the file name (``"command line"`` for options, ``"--set"`` ...).
        key: the key path inside it (``"(file)"``, ``"(toml syntax)"`` for whole-file
            problems).
        message: what is wrong (whitespace folded to single spaces).
    """

    def __init__(self, file: str | os.PathLike, key: str, message: str):
        self.file = str(file)
        self.key = str(key)
        self.message = " ".join(str(message).split())
        super().__init__(f"{self.file}: {self.key}: {self.message}")

    def __reduce__(self):  # picklable across processes with its three fields
        return (type(self), (self.file, self.key, self.message))


def type_name(value: Any) -> str:
    """TOML name of a value's type, for messages (``"an integer"``, ``"a table"``)."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list | tuple):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


# --------------------------------------------------------------------------------------
# Scalars.


def number(file: str, key: str, value: Any) -> float:
    """A finite real number (TOML integer or float; booleans are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(file, key, f"expected a number, got {type_name(value)}")
    try:
        x = float(value)
    except OverflowError:  # a TOML integer beyond float range
        raise ConfigError(file, key, "must be finite, got a huge integer") from None
    if not math.isfinite(x):
        raise ConfigError(file, key, f"must be finite, got {value}")
    return x


def at_least(
    file: str, key: str, value: Any, lower: float, inclusive: bool = True
) -> float:
    """A finite number ≥ ``lower`` (``> lower`` when not ``inclusive``)."""
    x = number(file, key, value)
    if x < lower or (x == lower and not inclusive):
        op = "≥" if inclusive else ">"
        raise ConfigError(file, key, f"must be {op} {lower:g}, got {x:g}")
    return x


def positive(file: str, key: str, value: Any) -> float:
    """A finite number > 0."""
    return at_least(file, key, value, 0.0, inclusive=False)


def nonnegative(file: str, key: str, value: Any) -> float:
    """A finite number ≥ 0."""
    return at_least(file, key, value, 0.0, inclusive=True)


def at_most(file: str, key: str, value: float, upper: float) -> float:
    """``value`` (already a number) ≤ ``upper``."""
    if value > upper:
        raise ConfigError(file, key, f"must be ≤ {upper:g}, got {value:g}")
    return value


def integer(
    file: str,
    key: str,
    value: Any,
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    """A TOML integer in [minimum, maximum] (either bound optional).

    ``maximum`` is the size limit of counts (scenarios, chunk sizes, samples) so that a
    typo such as ``10**15`` is refused before anything is allocated.
    """
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(file, key, f"expected an integer, got {type_name(value)}")
    if minimum is not None and value < minimum:
        raise ConfigError(file, key, f"must be ≥ {minimum}, got {value}")
    if maximum is not None and value > maximum:
        raise ConfigError(file, key, f"must be ≤ {maximum:,}, got {value:,}")
    return int(value)


def uint32(file: str, key: str, value: Any) -> int:
    """An integer seed in [0, 2**32)."""
    x = integer(file, key, value, 0)
    if x >= UINT32_LIMIT:
        raise ConfigError(file, key, "must be < 2**32")
    return x


def boolean(file: str, key: str, value: Any) -> bool:
    """A TOML boolean."""
    if not isinstance(value, bool):
        raise ConfigError(file, key, f"expected a boolean, got {type_name(value)}")
    return value


def string(file: str, key: str, value: Any) -> str:
    """A TOML string."""
    if not isinstance(value, str):
        raise ConfigError(file, key, f"expected a string, got {type_name(value)}")
    return value


def choice(file: str, key: str, value: Any, choices: Sequence[str]) -> str:
    """One of ``choices`` (a string)."""
    string(file, key, value)
    if value not in choices:
        allowed = " | ".join(choices)
        raise ConfigError(file, key, f"must be one of {allowed}, got {value!r}")
    return value


def name(file: str, key: str, value: Any) -> str:
    """A run name: a non-empty string usable as a file name (no ``/``)."""
    if not isinstance(value, str) or not value or any(c in value for c in "/\\\0"):
        raise ConfigError(file, key, "must be a non-empty string without '/'")
    return value


# --------------------------------------------------------------------------------------
# Arrays and tables.


def vector(file: str, key: str, value: Any, n: int, what: str) -> tuple[float, ...]:
    """An array of exactly ``n`` finite numbers; ``what`` names it (``"a pair"``)."""
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} elements" if isinstance(value, list) else type_name(value)
        raise ConfigError(file, key, f"must be {what}, got {got}")
    return tuple(number(file, f"{key}[{j}]", v) for j, v in enumerate(value))


def number_range(
    file: str, key: str, value: Any, lower: float, inclusive: bool = True
) -> tuple[float, float]:
    """A ``[low, high]`` pair (or one number: low = high) of finite numbers ≥ lower."""
    if isinstance(value, list):
        if len(value) != 2:
            raise ConfigError(
                file, key, f"must be [low, high] or a number, got {len(value)} elements"
            )
        lo, hi = (number(file, f"{key}[{j}]", v) for j, v in enumerate(value))
    else:
        lo = hi = number(file, key, value)
    for j, x in enumerate((lo, hi)):
        sub = f"{key}[{j}]" if isinstance(value, list) else key
        at_least(file, sub, x, lower, inclusive)
    if hi < lo:
        raise ConfigError(file, key, f"low {lo:g} > high {hi:g}")
    return lo, hi


def integer_range(
    file: str, key: str, value: Any, lower: int, upper: int | None = None
) -> tuple[int, int]:
    """A ``[min, max]`` pair (or one integer: min = max), integers in [lower, upper]."""
    if isinstance(value, list):
        if len(value) != 2:
            raise ConfigError(
                file,
                key,
                f"must be [min, max] or an integer, got {len(value)} elements",
            )
        lo, hi = (
            integer(file, f"{key}[{j}]", v, lower, upper) for j, v in enumerate(value)
        )
    else:
        lo = hi = integer(file, key, value, lower, upper)
    if hi < lo:
        raise ConfigError(file, key, f"min {lo} > max {hi}")
    return lo, hi


def table(file: str, key: str, value: Any) -> dict[str, Any]:
    """A TOML table."""
    if not isinstance(value, dict):
        raise ConfigError(file, key, f"must be a table, got {type_name(value)}")
    return value


def table_array(file: str, key: str, value: Any) -> list[dict[str, Any]]:
    """An array of tables (``[[key]]``)."""
    if not isinstance(value, list) or not all(isinstance(t, dict) for t in value):
        raise ConfigError(file, key, f"must be an array of tables ([[{key}]])")
    return value


def check_keys(
    file: str,
    prefix: str,
    values: Mapping[str, Any],
    required: Sequence[str] = (),
    optional: Sequence[str] = (),
) -> None:
    """Every key of ``values`` is required or optional; every required one is present.

    ``prefix`` is prepended to the key in messages (``"usv."``).
    """
    for key in values:
        if key not in required and key not in optional:
            raise ConfigError(file, f"{prefix}{key}", "unknown key")
    for key in required:
        if key not in values:
            raise ConfigError(file, f"{prefix}{key}", "missing required key")


# --------------------------------------------------------------------------------------
# Derived quantities.


def steps(
    file: str,
    key: str,
    duration: float,
    dt: float,
    maximum: int = MAX_STEPS,
    too_short: str | None = None,
) -> int:
    """The step count K = round(duration/dt) of a run, checked to be in [1, maximum].

    Args:
        file, key: where ``duration`` came from (the message names it).
        duration, dt: s, both already checked finite and > 0.
        maximum: the longest run accepted (default :data:`MAX_STEPS`), so that a
            duration such as 1e9 s is refused before anything is allocated.
        too_short: message for K < 1 (default names duration and dt).
    """
    ratio = duration / dt
    if not math.isfinite(ratio) or ratio >= maximum + 0.5:
        raise ConfigError(
            file,
            key,
            f"{duration:g} s at dt {dt:g} s is {ratio:.3g} steps, more than the "
            f"limit of {maximum:,}",
        )
    count = int(round(ratio))
    if count < 1:
        raise ConfigError(
            file, key, too_short or f"{duration:g} s is shorter than dt {dt:g} s"
        )
    return count


# --------------------------------------------------------------------------------------
# Files.


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; a missing file, I/O and syntax errors raise ConfigError."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(path, "(file)", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "(file)", "is a directory, not a file") from None
    except OSError as err:
        raise ConfigError(path, "(file)", err.strerror or str(err)) from None
    except UnicodeDecodeError as err:
        raise ConfigError(path, "(toml)", f"not UTF-8 text: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(path, "(toml syntax)", str(err)) from None


def loads_toml(text: str, file: str) -> dict[str, Any]:
    """Parse TOML text (a built-in default, an embedded scenario) as ``file``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(file, "(toml syntax)", str(err)) from None
