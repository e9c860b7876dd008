"""Atomic file writes: a reader sees the old file or the new one, never half of one."""

from __future__ import annotations

import os
import secrets
from pathlib import Path


def atomic_write(path: str | os.PathLike, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder.

    The temporary file is written, flushed and fsync'ed, then renamed over ``path``
    with :func:`os.replace` (atomic on POSIX within one file system), and the folder
    is fsync'ed so that the rename survives a crash. An existing file at ``path`` is
    never left truncated; on any failure (Ctrl-C included) the temporary file is
    removed and the error propagates.

    The temporary file is created with mode 0o666, which the kernel reduces by the
    process umask: the result has the mode a plain ``open(path, "w")`` gives, and the
    umask is never changed.

    Args:
        path: destination file; its folder must exist.
        data: the contents; ``str`` is written as UTF-8.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    folder = path.parent
    fd, tmp = _create_temp(folder, path.name)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_folder(folder)


def _create_temp(folder: Path, name: str) -> tuple[int, Path]:
    """A new, exclusive ``.NAME.XXXXXXXX.tmp`` in ``folder``: (descriptor, path)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = folder / f".{name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name for {folder / name}")


def _fsync_folder(folder: Path) -> None:
    """fsync a folder so that a rename in it is durable (skipped where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
