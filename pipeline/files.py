"""Writing files so that nothing is ever half-written, and where the caches live: the one place
for both (every command and cache of the project writes through these functions).

* :func:`atomic_write_bytes` / :func:`atomic_write_text`: the data goes to a uniquely named
  temporary file beside the target (``tempfile``: it cannot collide with a user's file or with a
  concurrent writer), is flushed and fsynced, then renamed over the target in one step. On any
  failure the temporary file is removed and the target is untouched.
* :func:`atomic_write_dir`: a folder of files appears complete or not at all (the same, for a
  directory: written under a unique temporary name, then renamed).
* :func:`cache_dir`: ``$HMR_STUDIO_CACHE/<kind>`` (default ``~/.cache/hmr-studio/<kind>``).
"""
from __future__ import annotations

import contextlib
import os
import pathlib
import shutil
import tempfile
from typing import BinaryIO, Callable, Mapping

CACHE_ENV = "HMR_STUDIO_CACHE"


def cache_dir(kind: str) -> pathlib.Path:
    """The cache folder for ``kind`` (e.g. "blankets", "surface"); not created here."""
    root = os.environ.get(CACHE_ENV)
    base = pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "hmr-studio"
    return base / kind


def _fsync_dir(path: pathlib.Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_with(path: str | os.PathLike, write: Callable[[BinaryIO], None], fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with what ``write(file)`` writes into a binary file."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with ``data``."""
    return atomic_write_with(path, lambda f: f.write(data), fsync)


def atomic_write_text(path: str | os.PathLike, text: str, fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with ``text`` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync)


def atomic_write_dir(final: str | os.PathLike, files: Mapping[str, bytes], tmp: str | os.PathLike | None = None,
                     exists: str = "replace") -> pathlib.Path:
    """Write the folder ``final`` holding ``files`` (name -> bytes) in one step.

    The files go to a temporary folder beside ``final``, are fsynced, then the folder is renamed to
    ``final``. ``tmp``: the temporary folder's path, for writers whose resume logic recognises its
    own partial folders by name (one left by a killed run is removed first); default a fresh,
    unique ``.<name>.XXXX``. ``exists``: "replace" (a folder already at ``final`` is replaced) or
    "keep" (it is kept and the new one dropped: a concurrent writer of the same, deterministic
    content got there first)."""
    final = pathlib.Path(final)
    if exists not in ("replace", "keep"):
        raise ValueError(f"atomic_write_dir: exists must be 'replace' or 'keep' (got {exists!r})")
    if tmp is None:
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    else:
        tmp = pathlib.Path(tmp)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    try:
        for name, data in files.items():
            with open(tmp / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        _fsync_dir(tmp)
        if final.is_dir() and exists == "replace":
            shutil.rmtree(final)
        try:
            os.replace(tmp, final)
        except OSError:
            if exists == "keep" and final.is_dir():
                shutil.rmtree(tmp)
                return final
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
