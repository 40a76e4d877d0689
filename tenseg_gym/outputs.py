"""Output files that never lose a user's work: paths checked before a long run, files
written atomically (a temporary file in the same folder, then ``os.replace``).

A failed write (full disk, Ctrl-C, a crash) leaves any previous file at that path as it
was: the new content only replaces it once it is complete. Used by every command that
writes (``tenseg paper | bench | train | eval``); it knows nothing of what it writes.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class OutputPathError(ValueError):
    """An output path that cannot be written; the message names it and says why."""


def _probe_folder(folder: Path, what: str) -> None:
    """Create ``folder`` if needed and check that a file can really be made in it (a
    permission check alone says nothing for root or on a read-only file system)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise OutputPathError(f"{what} {folder}: a file is in the way of this folder") from None
    except OSError as exc:
        raise OutputPathError(
            f"{what} {folder}: cannot create the folder ({exc.strerror})"
        ) from None
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".tenseg-probe-"):
            pass
    except OSError as exc:
        raise OutputPathError(f"{what} {folder}: not writable ({exc.strerror})") from None


def check_output_file(path: str | Path, what: str = "output file") -> Path:
    """Check before any work that ``path`` can be written: not a folder, its folder
    creatable and writable. Returns the path; raises :class:`OutputPathError`."""
    if str(path).endswith(("/", os.sep)) or Path(path).is_dir():
        raise OutputPathError(f"{what} {path}: names a folder, not a file")
    path = Path(path)
    _probe_folder(path.parent if str(path.parent) else Path("."), what)
    return path


def check_output_folder(path: str | Path, what: str = "output folder", empty: bool = False) -> Path:
    """Check before any work that files can be written into folder ``path`` (created if
    missing). With ``empty=True`` a folder that already holds files is refused."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(f"{what} {path}: is a file, not a folder")
    if empty and path.is_dir() and any(path.iterdir()):
        raise OutputPathError(
            f"{what} {path}: is not empty (it holds an earlier run; pass --overwrite to "
            "replace it, or choose another folder)"
        )
    _probe_folder(path, what)
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; on success it replaces ``path`` in
    one ``os.replace``, on any exception it is removed and ``path`` is left untouched.

    The temporary name keeps the suffix of ``path`` (libraries such as matplotlib and
    stable-baselines3 choose the format by it).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}"
    )
    os.close(handle)
    temporary_path = Path(temporary)
    os.chmod(temporary_path, 0o666 & ~_umask())  # mkstemp makes 0600; a plain open would not
    try:
        yield temporary_path
        os.replace(temporary_path, path)
    except BaseException:
        with contextlib.suppress(OSError):
            temporary_path.unlink()
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns the path.

    A write that fails (full disk, file-size limit) raises :class:`OutputPathError`
    naming the path, and any earlier file at ``path`` is left as it was.
    """
    try:
        with atomic_path(path) as temporary:
            with open(temporary, "w", encoding="utf-8") as handle:
                handle.write(text)
                handle.flush()
                os.fsync(handle.fileno())
    except OSError as exc:
        raise OutputPathError(
            f"{path}: could not be written ({exc.strerror or exc}); an earlier file there "
            "is unchanged"
        ) from None
    return Path(path)


def write_json(path: str | Path, data: Any, indent: int | None = 1) -> Path:
    """``data`` as JSON (NaN is refused: JSON has none) written atomically."""
    return write_text(path, json.dumps(data, indent=indent, allow_nan=False) + "\n")
