"""Crash-safe file writes: every output is written under a temporary name and renamed.

A reader (or a resumed run) sees either the previous complete file or the new complete
file, never half of one (docs/design.md#atomic-writes). The temporary file lives in the target's
folder, so ``os.replace`` is an atomic rename on the same file system; its data is
flushed to disk (``fsync``) before the rename, and the folder entry after it.
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import secrets
from pathlib import Path
from typing import IO, Any, Callable, Iterator

_TEMP_RE = re.compile(r"^\..+\.tmp-[0-9a-f]{12}(\.[^.]+)?$")


def temp_path(path: str | Path) -> Path:
    """A fresh temporary name beside ``path`` that keeps its extension.

    ``frames/0007.usdc`` gives ``frames/.0007.tmp-<12 hex>.usdc``: hidden, unique per
    call, and still ending in ``.usdc`` so that tools choosing a format by extension
    (USD's ``Sdf.Layer.Export``) write the right one.
    """
    path = Path(path)
    return path.with_name(f".{path.stem}.tmp-{secrets.token_hex(6)}{path.suffix}")


def is_temp_name(name: str) -> bool:
    """True for names made by :func:`temp_path` (left behind only by a killed process)."""
    return _TEMP_RE.match(name) is not None


def remove_stale_temps(folder: str | Path) -> list[Path]:
    """Deletes the temporary files a killed writer left in ``folder``; returns them."""
    folder = Path(folder)
    removed = []
    if folder.is_dir():
        for entry in folder.iterdir():
            if entry.is_file() and is_temp_name(entry.name):
                entry.unlink(missing_ok=True)
                removed.append(entry)
    return removed


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    # Makes the rename itself durable; not every platform can open a folder (Windows).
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


@contextlib.contextmanager
def atomic_output_path(path: str | Path, _synced: bool = False) -> Iterator[Path]:
    """Yields a temporary path for a tool that writes files by name; renames it onto ``path``.

    On a normal exit the temporary file is flushed to disk and renamed onto ``path``
    (replacing it atomically); if the body raises, the temporary file is removed, the
    previous ``path`` is left untouched and the exception propagates. The body must
    create the file (a missing file at exit is an error).
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        if not tmp.is_file():
            raise FileNotFoundError(f"{tmp}: the writer did not create the temporary file for {path}")
        if not _synced:
            _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


@contextlib.contextmanager
def atomic_write(path: str | Path, mode: str = "wb", encoding: str | None = None) -> Iterator[IO]:
    """Opens a temporary file beside ``path`` for writing; renames it onto ``path`` on success.

    ``mode`` is ``"wb"`` or ``"w"`` (text, UTF-8 unless ``encoding`` says otherwise). The
    file is created with the usual permissions (0o666 less the umask), flushed and
    ``fsync``-ed, then ``os.replace``-d onto ``path``. If the body raises, the temporary
    file is removed, the old ``path`` stays as it was and the exception propagates.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_write mode must be 'w' or 'wb', got {mode!r}")
    path = Path(path)
    with atomic_output_path(path, _synced=True) as tmp:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        if mode == "w":
            f = os.fdopen(fd, mode, encoding=encoding or "utf-8", newline="\n")
        else:
            f = os.fdopen(fd, mode)
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_write_text(path: str | Path, text: str, encoding: str = "utf-8") -> None:
    """Writes ``text`` to ``path`` atomically."""
    with atomic_write(path, "w", encoding=encoding) as f:
        f.write(text)


def atomic_write_json(path: str | Path, obj: Any, default: Callable[[Any], Any] | None = None,
                      indent: int = 2) -> None:
    """Writes ``obj`` as strict JSON (no NaN/Infinity literals) to ``path`` atomically.

    The text is produced before the file is opened, so an object that cannot be
    serialised leaves the old file in place.
    """
    text = json.dumps(obj, indent=indent, allow_nan=False, default=default) + "\n"
    atomic_write_text(path, text)
