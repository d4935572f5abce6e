"""Run folders: checked before anything starts, locked while in use, written atomically.

A run folder is what ``skyservo run --out DIR`` (and the plant's and report's ``--out``) fills.
The rules (docs/reliability.md):

* :func:`check_out_dir` refuses, with one line naming the path, an ``--out`` that is an existing
  file, lies under a file, or sits on a place that cannot be written (read-only mount, missing
  permission). Permission bits alone do not decide (root ignores them): a read-only file system
  is read from ``statvfs`` and the nearest existing folder gets a write probe.
* :class:`RunFolderLock` holds an exclusive ``flock`` on ``DIR/.skyservo.lock`` (which holds the
  holder's PID) while a run uses the folder; a second run into it fails naming the holder. The
  kernel drops a ``flock`` when its holder dies, so a crashed run never leaves the folder locked
  (a stale lock file with a dead PID is simply locked again).
* A folder that holds a finished run (``metrics.json`` or ``flight.tlog``) is replaced only when
  asked (``overwrite``); then only the file names the run itself writes are removed: nothing
  here deletes a file it did not write.
* :func:`write_atomic` writes a file as a whole or not at all (temporary file in the same folder,
  fsync, rename, fsync of the folder), so a full disk leaves the previous file or none, never
  a truncated one.

Errors are :class:`RunFolderError` (a :class:`~flightcore.errors.ConfigError`: the command line
turns it into one line and exit code 2); :func:`write_atomic` raises :class:`WriteError` (an
``OSError`` with a one-line message) so a caller can tell a full disk from a bad ``--out``.
"""

from __future__ import annotations

import errno
import fcntl
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from flightcore.errors import ConfigError

LOCK_NAME = ".skyservo.lock"
# Files whose presence marks a finished run (replaced only with overwrite).
FINISHED_MARKERS = ("metrics.json", "flight.tlog")


class RunFolderError(ConfigError):
    """A run folder that cannot be used: bad path, in use, or a finished run without overwrite."""


class WriteError(OSError):
    """An atomic write that failed (full disk, I/O error); ``str()`` is one line."""

    def __str__(self) -> str:
        return str(self.strerror)


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _is_read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _write_probe(folder: Path) -> str | None:
    """None if a file can be created in ``folder``, else the reason (errno text)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".skyservo-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    os.unlink(name)
    return None


def check_out_dir(path: str | os.PathLike, what: str = "--out") -> Path:
    """Refuse an output folder that cannot work, before anything is started or created.

    Returns the path. Raises :class:`RunFolderError` with one line naming ``path`` when it is an
    existing file (or another non-folder), lies under a file, or is on a read-only file system or
    a folder this process cannot write. Creates nothing (the probe file is removed at once).
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise RunFolderError(f"{what} {str(p)!r} exists and is not a folder")
    base = _nearest_existing(p.absolute())
    if not base.is_dir():
        raise RunFolderError(f"{what} {str(p)!r} lies under {str(base)!r}, which is a file, not a folder")
    if _is_read_only_fs(base):
        raise RunFolderError(f"{what} {str(p)!r}: {str(base)!r} is on a read-only file system")
    why = _write_probe(base)
    if why is not None:
        raise RunFolderError(f"{what} {str(p)!r}: cannot write in {str(base)!r}: {why}")
    return p


def finished_run(path: Path) -> str | None:
    """The first file that marks a finished run in ``path`` (None if none)."""
    return next((n for n in FINISHED_MARKERS if (path / n).exists()), None)


class RunFolderLock:
    """An exclusive, crash-safe lock on a run folder (``with RunFolderLock(dir): ...``).

    ``acquire`` creates the folder, takes ``flock(LOCK_EX | LOCK_NB)`` on ``dir/.skyservo.lock``
    and writes this PID into it; a folder locked by a live process raises
    :class:`RunFolderError` naming its PID. ``release`` removes the lock file (before unlocking,
    and an acquirer checks that the file it locked is still the one at the path, so a
    release racing an acquire cannot leave two holders).
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> RunFolderLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = _read_pid(fd)
                os.close(fd)
                if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise RunFolderError(f"run folder {str(self.folder)!r}: cannot lock {self.path.name}: "
                                         f"{exc.strerror}") from None
                who = f"PID {holder}" if holder else "another process"
                raise RunFolderError(f"run folder {str(self.folder)!r} is in use by {who} "
                                     f"(lock {self.path}); choose another --out") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)          # the holder released (and removed) it meanwhile: lock the new file
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink()
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> RunFolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None


def prepare_run_folder(folder: Path, own_files: Iterable[str], overwrite: bool) -> list[str]:
    """In a locked folder: refuse a finished run unless ``overwrite``; then remove the previous
    run's files among ``own_files`` (the names the run itself writes) and nothing else.

    Returns the names removed. Raises :class:`RunFolderError` for a finished run without
    ``overwrite``.
    """
    done = finished_run(folder)
    if done is not None and not overwrite:
        raise RunFolderError(f"run folder {str(folder)!r} holds a finished run ({done}); "
                             "give --overwrite to replace it, or another --out")
    removed = []
    for name in own_files:
        p = folder / name
        if p.is_file() or p.is_symlink():
            p.unlink()
            removed.append(name)
    return removed


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write ``data`` to ``path`` as a whole or not at all.

    A temporary file in the same folder is written, flushed and fsync'ed, then renamed over
    ``path`` (atomic on POSIX), then the folder is fsync'ed. On any failure the temporary file is
    removed and :class:`WriteError` says, in one line, which file and why (e.g. ENOSPC); ``path``
    keeps its previous content or stays absent.
    """
    p = Path(path)
    buf = data.encode() if isinstance(data, str) else bytes(data)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
        os.fchmod(fd, _file_mode(p))
        with os.fdopen(fd, "wb") as fh:
            fh.write(buf)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, p)
        tmp = None
        _fsync_dir(p.parent)
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise WriteError(exc.errno or errno.EIO, f"cannot write {p}: {reason}") from None
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def _file_mode(p: Path) -> int:
    """The permission bits a plain open() would give: the existing file's, else 0o666 & ~umask."""
    try:
        return p.stat().st_mode & 0o7777
    except OSError:
        mask = os.umask(0o022)
        os.umask(mask)
        return 0o666 & ~mask


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
