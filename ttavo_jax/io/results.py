"""Results files: CSV tables, NPZ archives and JSON records (docs/files.md).

Every writer goes through :func:`ttavo_jax.io.atomic.atomic_write`, so a reader sees
the old file or the new one. The text forms are deterministic: the same values give
the same bytes (a resumed sweep rewrites identical results).
"""

from __future__ import annotations

import io
import json
import math
import os
import zipfile
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ttavo_jax.io.atomic import atomic_write


def format_cell(value: Any, digits: int) -> str:
    """Deterministic text of one cell: booleans ``1``/``0``, integers exact, floats
    with ``digits`` significant digits (``inf``, ``-inf``; NaN → empty)."""
    if isinstance(value, bool | np.bool_):
        return "1" if value else "0"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        x = float(value)
        if math.isnan(x):
            return ""
        if math.isinf(x):
            return "inf" if x > 0 else "-inf"
        return f"{x:.{digits}g}"
    return str(value)


def csv_cell(text: str) -> str:
    """A CSV field, quoted (``""`` for ``"``) if it holds a comma, quote or newline."""
    if any(c in text for c in ',"\n'):
        return '"' + text.replace('"', '""') + '"'
    return text


def csv_text(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A CSV document (``\\n`` line ends, a final newline) of text cells."""
    lines = [",".join(csv_cell(h) for h in header)]
    lines += [",".join(csv_cell(c) for c in row) for row in rows]
    return "\n".join(lines) + "\n"


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An uncompressed ``.npz`` archive of ``arrays`` (no pickled objects)."""
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


class CorruptFile(ValueError):
    """A file that exists but cannot be read as what it should be."""


def read_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (loaded, file closed).

    Raises:
        FileNotFoundError: no file at ``path``.
        CorruptFile: the file is truncated, not an archive or holds objects.
    """
    try:
        with np.load(path, allow_pickle=False) as f:
            return {k: f[k] for k in f.files}
    except FileNotFoundError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as err:
        raise CorruptFile(f"{path}: {type(err).__name__}: {err}") from None


def json_ready(value: Any) -> Any:
    """``value`` with NumPy scalars and arrays as Python values and non-finite floats
    as None (strict JSON has no NaN or infinity)."""
    if isinstance(value, Mapping):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def json_text(record: Mapping[str, Any]) -> str:
    """Strict JSON text of ``record`` (:func:`json_ready`), indented, final newline."""
    return json.dumps(json_ready(record), indent=1, allow_nan=False) + "\n"


def write_json(path: str | os.PathLike, record: Mapping[str, Any]) -> None:
    """Write ``record`` as :func:`json_text` atomically."""
    atomic_write(path, json_text(record))
