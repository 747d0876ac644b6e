"""Writing files so that nothing is ever half-written, the output folders commands write into,
and where the caches live: the one place for all three (every command and cache of the project
writes through these functions).

* :func:`atomic_write_bytes` / :func:`atomic_write_text`: the data goes to a uniquely named
  temporary file beside the target (``tempfile``: it cannot collide with a user's file or with a
  concurrent writer), is flushed and fsynced, then renamed over the target in one step. On any
  failure the temporary file is removed and the target is untouched; the ``OSError`` names the
  target (``filename``).
* :func:`atomic_write_dir`: a folder of files appears complete or not at all (the same, for a
  directory: written under a unique temporary name ``.<name>.partial-<tag>XXXXXXXX``, then renamed).
* :func:`claim_output_dir`: the guard every writing command puts in front of its ``--out``
  folder (docs/conventions.md, "Output folders"): it refuses ``""``, a path that is a file or a
  dangling symbolic link, and a non-empty folder that holds no identity marker of the same kind;
  it writes the marker first into a new or empty folder; and it holds an exclusive lock
  (``fcntl.flock`` on ``.hmr-studio.lock`` inside the folder) for the run's lifetime, so a second
  run on the same folder refuses with one line naming the holder's pid.
  :meth:`OutputDir.remove_partials` removes what a killed run of the folder's owner left behind,
  and nothing else.
* :func:`cache_dir`: ``$HMR_STUDIO_CACHE/<kind>`` (default ``~/.cache/hmr-studio/<kind>``).
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import pathlib
import re
import shutil
import tempfile
from typing import BinaryIO, Callable, Mapping

try:  # POSIX; elsewhere the folder lock is a no-op
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None

CACHE_ENV = "HMR_STUDIO_CACHE"
MARKER = ".hmr-studio.json"           # the identity marker of an output folder (default)
LOCK = ".hmr-studio.lock"             # the lock file inside an output folder
MARKER_FORMAT = 1
_MARKER_MAX_BYTES = 1 << 20

# what atomic writes leave behind when they are killed: ".<target>.partial[-<tag>XXXXXXXX]" folders
# (atomic_write_dir; the bare ".<target>.partial" of earlier versions too) and ".<target>.XXXXXXXX.tmp"
# files (atomic_write_with, tempfile's 8 random characters)
_PARTIAL_DIR = re.compile(r"^\.(?P<target>.+)\.partial(?:-[^/]*)?$", re.S)
_PARTIAL_FILE = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}\.tmp$", re.S)


def cache_dir(kind: str) -> pathlib.Path:
    """The cache folder for ``kind`` (e.g. "blankets", "surface"); not created here."""
    root = os.environ.get(CACHE_ENV)
    base = pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "hmr-studio"
    return base / kind


# ----------------------------------------------------------------------------------------------
# atomic writes


def _fsync_dir(path: pathlib.Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _name_target(e: OSError, path) -> OSError:
    """``e`` naming ``path`` when it names no file (a failed write() or fsync() does not)."""
    if getattr(e, "filename", None) is None:
        with contextlib.suppress(AttributeError, TypeError):
            e.filename = str(path)
    return e


def atomic_write_with(path: str | os.PathLike, write: Callable[[BinaryIO], None], fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with what ``write(file)`` writes into a binary file."""
    path = pathlib.Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise _name_target(e, path)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise _name_target(e, path)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes, fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with ``data``."""
    return atomic_write_with(path, lambda f: f.write(data), fsync)


def atomic_write_text(path: str | os.PathLike, text: str, fsync: bool = True) -> pathlib.Path:
    """Atomically create or replace ``path`` with ``text`` (UTF-8)."""
    return atomic_write_bytes(path, text.encode("utf-8"), fsync)


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def partial_prefix(name: str, tag: str = "") -> str:
    """The name prefix of the temporary folder :func:`atomic_write_dir` assembles ``name`` in."""
    return f".{name}.partial-{tag}"


def partial_target(entry: str) -> str | None:
    """The name whose write left the temporary ``entry`` behind (a folder of :func:`atomic_write_dir`
    or a file of :func:`atomic_write_with`), or None when ``entry`` is not such a name."""
    m = _PARTIAL_DIR.match(entry) or _PARTIAL_FILE.match(entry)
    return m.group("target") if m else None


def atomic_write_dir(final: str | os.PathLike, files: Mapping[str, bytes], exists: str = "replace",
                     tag: str = "") -> pathlib.Path:
    """Write the folder ``final`` holding ``files`` (name -> bytes, written in this order) in one step.

    The files go to a fresh, uniquely named temporary folder beside ``final``
    (``.<name>.partial-<tag>XXXXXXXX``, ``tempfile.mkdtemp``: it cannot collide with a user's name,
    another writer or another folder's partial), are fsynced, then the folder is renamed to
    ``final``. ``exists``: "replace" (a folder already at ``final`` is replaced: callers pass it only
    for folders their own run owns) or "keep" (it is kept and the new one dropped: a concurrent
    writer of the same, deterministic content got there first). ``tag``: extra text in the
    temporary name (e.g. host and pid), for the writer's own resume logic."""
    final = pathlib.Path(final)
    if exists not in ("replace", "keep"):
        raise ValueError(f"atomic_write_dir: exists must be 'replace' or 'keep' (got {exists!r})")
    try:
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=partial_prefix(final.name, tag), dir=final.parent))
    except OSError as e:
        raise _name_target(e, final)
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # the mode a plain mkdir gives (mkdtemp's is 0700)
        for name, data in files.items():
            with open(tmp / name, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        _fsync_dir(tmp)
        if final.is_dir() and not final.is_symlink() and exists == "replace":
            shutil.rmtree(final)
        try:
            os.replace(tmp, final)
        except OSError:
            if exists == "keep" and final.is_dir():
                shutil.rmtree(tmp)
                return final
            raise
    except BaseException as e:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(e, OSError):
            raise _name_target(e, final)
        raise
    return final


def os_error_line(e: OSError) -> str:
    """One line for a failed file operation: ``cannot write PATH: No space left on device (ENOSPC)``."""
    what = e.filename if getattr(e, "filename", None) is not None else "?"
    code = errno.errorcode.get(e.errno or 0, "")
    reason = e.strerror or str(e) or type(e).__name__
    return f"cannot write {what}: {reason}" + (f" ({code})" if code else "")


# ----------------------------------------------------------------------------------------------
# output folders


class OutputDirError(ValueError):
    """A folder a command must not write into: one line naming the flag, the folder and why."""


class OutputDirBusy(OutputDirError):
    """Another run holds the folder's lock (``pid``: the holder's, when known)."""

    def __init__(self, message: str, pid: int | None = None):
        super().__init__(message)
        self.pid = pid


def output_path(path, flag: str = "--out") -> pathlib.Path:
    """``path`` as a folder a command may create or write into, or :class:`OutputDirError` for
    ``""`` (it would mean the current directory), a NUL byte, a path that exists and is not a
    directory, or a dangling symbolic link."""
    text = "" if path is None else os.fspath(path)
    if not str(text).strip():
        raise OutputDirError(f"{flag}: must name a folder; use '.' for the current directory (got {text!r})")
    if "\x00" in str(text):
        raise OutputDirError(f"{flag}: a folder name cannot contain a NUL byte (got {_short(text)})")
    p = pathlib.Path(text)
    if os.path.islink(p) and not os.path.exists(p):
        raise OutputDirError(f"{flag}: {p} is a symbolic link to nothing ({os.readlink(p)}); "
                             f"use a real folder (got {_short(str(p))})")
    if os.path.lexists(p) and not p.is_dir():
        raise OutputDirError(f"{flag}: {p} exists and is not a directory (got {_short(str(p))})")
    return p


def _short(value, limit: int = 200) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def marker_bytes(kind: str, identity: str | None = None) -> bytes:
    """The default marker's content (deterministic: the same command gives the same bytes)."""
    return (json.dumps({"tool": "hmr-studio", "format": MARKER_FORMAT, "kind": kind, "identity": identity},
                       indent=1, sort_keys=True) + "\n").encode()


def _read_marker(path: pathlib.Path) -> dict | None:
    try:
        with open(path, "rb") as f:
            data = f.read(_MARKER_MAX_BYTES + 1)
        rec = json.loads(data.decode("utf-8")) if len(data) <= _MARKER_MAX_BYTES else None
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("tool") == "hmr-studio" else None


def _default_check(kind: str, identity: str | None, flag: str, root: pathlib.Path) -> Callable[[pathlib.Path], None]:
    def check(marker: pathlib.Path) -> None:
        rec = _read_marker(marker)
        if rec is None:
            raise OutputDirError(f"{flag}: {root} holds an unreadable {marker.name}; it was not written by this "
                                 f"hmr-studio, use another folder (got {_short(str(root))})")
        if rec.get("kind") != kind:
            raise OutputDirError(f"{flag}: {root} holds the output of 'hmr-studio {rec.get('kind')}', not of "
                                 f"'hmr-studio {kind}'; use another folder (got {_short(str(root))})")
        if identity is not None and rec.get("identity") != identity:
            raise OutputDirError(f"{flag}: {root} holds the output of another {kind} (other settings: a different "
                                 f"scene, seed or options); rerun with those to resume, or use another folder "
                                 f"(got {_short(str(root))})")
    return check


def _ignorable(name: str, marker: str) -> bool:
    """Entries an unowned folder may hold and still count as empty: our lock files and a killed
    marker write's temporary file."""
    return name.startswith(LOCK) or (name.startswith(f".{marker}.") and name.endswith(".tmp"))


def counts_as_empty(root: pathlib.Path, marker: str) -> bool:
    """Whether the folder ``root`` holds nothing but what :func:`claim_output_dir` ignores (its lock
    files and a killed marker write's temporary file)."""
    return not [e for e in os.listdir(root) if not _ignorable(e, marker)]


def _inspect(root: pathlib.Path, kind: str, flag: str, marker: str, check, describe: str) -> bool:
    """True if ``root`` holds ``marker`` (and ``check`` accepts it), False if it is missing or empty;
    raises OutputDirError for anything else. Touches nothing."""
    if not os.path.lexists(root):
        return False
    m = root / marker
    if os.path.lexists(m):
        if m.is_symlink() or not m.is_file():
            raise OutputDirError(f"{flag}: {root}: {marker} is not a regular file; use another folder "
                                 f"(got {_short(str(root))})")
        check(m)
        return True
    try:
        entries = [e for e in os.listdir(root) if not _ignorable(e, marker)]
    except OSError as e:
        raise _name_target(e, root)
    if entries:
        raise OutputDirError(f"{flag}: {root} exists and is not {describe} (no {marker}; it holds "
                             f"{_short(sorted(entries)[0], 60)}{' and more' if len(entries) > 1 else ''}); "
                             f"nothing was written: use an empty or new folder (got {_short(str(root))})")
    return False


def _same_file(fd: int, path: pathlib.Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_ino, a.st_dev) == (b.st_ino, b.st_dev)


def _pid_of(path: pathlib.Path) -> int | None:
    try:
        pid = int(path.read_text(encoding="ascii").split()[0])
    except (OSError, ValueError, IndexError):
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:  # a stale pid of a killed run
        return None
    except OSError:  # alive, another user's
        pass
    return pid


def _lock(path: pathlib.Path, shared: bool, busy: Callable[[int | None], OutputDirError]) -> int:
    """An fd of ``path`` holding an flock (shared or exclusive), never blocking: ``busy(pid)`` is
    raised when another process holds a conflicting lock. A lock file its releasing holder
    unlinked under us is opened again."""
    for _ in range(50):
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        if fcntl is None:
            return fd
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except OSError as e:
            gone = not _same_file(fd, path)
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                if gone:
                    continue
                raise busy(_pid_of(path)) from None
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
                return os.open(path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))  # no locks on this file system
            raise _name_target(e, path)
        if not _same_file(fd, path):  # locked a file its holder had just removed
            os.close(fd)
            continue
        if not shared:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return fd
    raise busy(None)


def _unlock(fd: int, path: pathlib.Path, shared: bool) -> None:
    """Release a lock from :func:`_lock`; the lock file is removed when no one else holds it."""
    try:
        if fcntl is not None:
            try:
                if shared:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # the last holder removes the file
                if _same_file(fd, path):
                    os.unlink(path)
            except OSError:
                pass
    finally:
        os.close(fd)


class OutputDir:
    """A claimed output folder (:func:`claim_output_dir`); a context manager that releases the lock.

    ``path``: the folder; ``kind``: the command; ``created``: this claim made the folder;
    ``resumed``: it already held this kind's marker; ``exclusive``: no other run shares it."""

    def __init__(self, path: pathlib.Path, kind: str, created: bool, resumed: bool, locks: list,
                 exclusive: bool = True, marker: str = MARKER):
        self.path, self.kind, self.created, self.resumed, self.exclusive = path, kind, created, resumed, exclusive
        self._locks = locks
        self._marker = marker

    def release(self) -> None:
        while self._locks:
            fd, lock_path, shared = self._locks.pop()
            _unlock(fd, lock_path, shared)

    def __enter__(self) -> "OutputDir":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is not None:
                self.discard_if_unused()
        finally:
            self.release()

    def discard_if_unused(self) -> bool:
        """A folder this claim created that still holds nothing but the marker (the run failed
        before writing anything): removed, so a failed run leaves no empty ``--out`` behind."""
        if not self.created:
            return False
        try:
            left = [e for e in os.listdir(self.path) if not e.startswith(LOCK)]
            if left != [self._marker]:
                return False
            os.unlink(self.path / self._marker)
        except OSError:
            return False
        self.release()
        with contextlib.suppress(OSError):
            os.rmdir(self.path)
        return True

    def __del__(self):  # a claim dropped without release: free the lock with the object
        with contextlib.suppress(Exception):
            self.release()

    def owns(self, folder) -> bool:
        """Whether ``folder`` is this claimed folder or lies inside it."""
        try:
            pathlib.Path(folder).resolve().relative_to(self.path.resolve())
        except (ValueError, OSError):
            return False
        return True

    def remove_partials(self, folder, keep: Callable[[str], bool] = lambda target: True) -> int:
        """Remove the temporary folders and files that a killed atomic write left in ``folder``
        (which must lie inside this claimed folder), for the targets ``keep(name)`` selects.
        Nothing else is touched (a symbolic link is unlinked, never followed). Returns how many."""
        folder = pathlib.Path(folder)
        if not self.owns(folder):
            raise ValueError(f"remove_partials: {folder} is not inside the claimed folder {self.path}")
        n = 0
        if not folder.is_dir():
            return 0
        for e in os.scandir(folder):
            target = partial_target(e.name)
            if target is None or not keep(target):
                continue
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(e.path, ignore_errors=True)
            else:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(e.path)
            n += 1
        return n


def claim_output_dir(path, kind: str, identity: str | None = None, *, flag: str = "--out", marker: str = MARKER,
                     check: Callable[[pathlib.Path], None] | None = None, content: bytes | None = None,
                     describe: str | None = None, shared: bool = False, sublock: str | None = None) -> OutputDir:
    """Claim the output folder ``path`` for a run of the command ``kind``; see the module doc.

    ``identity``: a digest of the run's settings stored in the default marker; a folder whose
    marker holds another identity is refused (None: any run of ``kind`` may resume it).
    ``marker``/``check``/``content``: a command with its own identity file (``generate.yaml``,
    ``run.json``) names it, the function that raises one line when an existing one is foreign, and
    the bytes to write. ``describe``: what a foreign folder is not ("a dataset folder").
    ``shared``/``sublock``: for runs that may share the folder (shards of one dataset), a shared
    lock on the folder plus an exclusive one on ``.hmr-studio.lock.<sublock>``; a run without
    ``shared`` excludes them all.

    Order: the path is checked and an existing folder inspected before anything is created; the
    folder is then created, locked, inspected again under the lock, and the marker written (only
    if missing or different). Raises :class:`OutputDirError` (bad folder, one line),
    :class:`OutputDirBusy` (another run holds it) or ``OSError`` (naming the path)."""
    root = output_path(path, flag)
    check = check or _default_check(kind, identity, flag, root)
    content = marker_bytes(kind, identity) if content is None else content
    describe = describe or f"an hmr-studio {kind} folder"
    _inspect(root, kind, flag, marker, check, describe)
    existed = os.path.lexists(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _name_target(e, root)

    def busy(pid: int | None) -> OutputDirBusy:
        who = f" (pid {pid})" if pid else ""
        return OutputDirBusy(f"{flag}: {root} is in use by another hmr-studio run{who}; wait for it to finish or "
                             f"use another folder (got {_short(str(root))})", pid)

    locks: list = []
    try:
        locks.append((_lock(root / LOCK, shared, busy), root / LOCK, shared))
        if sublock:
            locks.append((_lock(root / f"{LOCK}.{sublock}", False, busy), root / f"{LOCK}.{sublock}", False))
        resumed = _inspect(root, kind, flag, marker, check, describe)
        for e in os.listdir(root):  # a killed marker write's temporary file
            if e.startswith(f".{marker}.") and e.endswith(".tmp"):
                with contextlib.suppress(OSError):
                    os.unlink(root / e)
        m = root / marker
        try:
            same = m.is_file() and m.read_bytes() == content
        except OSError:
            same = False
        if not same:
            atomic_write_bytes(m, content)
    except BaseException:
        for fd, lock_path, sh in reversed(locks):
            _unlock(fd, lock_path, sh)
        if not existed:  # a folder this claim made: remove it if it holds nothing
            with contextlib.suppress(OSError):
                os.rmdir(root)
        raise
    return OutputDir(root, kind, not existed, resumed, locks, exclusive=not shared, marker=marker)


def check_output_dir(path, kind: str, *, flag: str = "--out", marker: str = MARKER,
                     check: Callable[[pathlib.Path], None] | None = None, describe: str | None = None) -> pathlib.Path:
    """The checks of :func:`claim_output_dir` that need no settings, touching nothing: for a
    command to refuse a bad ``--out`` before it spends time (any marker of ``kind`` passes when
    ``check`` is None). Returns the path."""
    root = output_path(path, flag)
    _inspect(root, kind, flag, marker, check or _default_check(kind, None, flag, root),
             describe or f"an hmr-studio {kind} folder")
    return root
