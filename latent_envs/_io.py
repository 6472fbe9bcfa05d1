"""Safe file access: atomic replacement, an exclusive lock on a run folder, JSON read from files.

A reader never sees a half-written file, a crash never loses the old one, two processes never
write into the same run folder at once, and nothing is written through a symbolic link that a
run folder holds: temporary files are created exclusively, the lock file is opened without
following links, and a failed write (a full disk, a read-only folder) is a ValueError naming
the file.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import mmap
import os
import re
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
from safetensors import SafetensorError

#: the lock file of a run folder; it holds the pid of the process that holds the lock
LOCK_NAME = ".latent-envs.lock"


def atomic_write(path: str | os.PathLike, write: Callable[[str], object]) -> Path:
    """Call ``write(tmp_path)``, then move the temporary file onto ``path``.

    The temporary file ``.<name>.XXXX.tmp`` is flock-ed while it is written, so that the
    temporary files that killed writes of the same target left behind (unlocked) are removed
    here, and those of a write in progress are not.
    """
    path = Path(path)
    prefix = f".{path.name}."
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_stale(path.parent, prefix)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=".tmp")  # O_EXCL: never a link
    except OSError as error:
        raise ValueError(f"cannot write {path}: {error.strerror or error}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the file normal permissions
        with contextlib.suppress(OSError):  # some filesystems (FUSE, 9p) cannot fsync
            os.fsync(fd)  # the new contents on disk before the name points at them
        os.replace(tmp, path)
    except (OSError, SafetensorError) as error:  # e.g. a full disk, wherever the writer reports it
        _unlink(tmp)
        raise ValueError(f"cannot write {path}: {getattr(error, 'strerror', None) or error}") from None
    except BaseException:
        _unlink(tmp)
        raise
    finally:
        os.close(fd)
    return path


def _unlink(path: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def _remove_stale(folder: Path, prefix: str) -> None:
    for tmp in folder.glob(f"{prefix}*.tmp"):
        try:
            fd = os.open(tmp, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
        except OSError:
            continue  # renamed or removed meanwhile
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            tmp.unlink(missing_ok=True)
        except OSError:
            pass  # a write in progress holds it
        finally:
            os.close(fd)


def _umask() -> int:
    """The process's umask: from ``/proc`` where there is one (setting it, even for a moment,
    would change it for the process's other threads), else set and restored."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0)
    os.umask(mask)
    return mask


def writable_folder(folder: str | os.PathLike, what: str) -> Path:
    """``folder``, created if missing; a ValueError naming it (as ``what``) if it cannot be
    created or written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{what} {folder} exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ValueError(f"cannot create {what} {folder}: {error.strerror or error}") from None
    if not os.access(folder, os.W_OK):
        raise ValueError(f"cannot write into {what} {folder}: permission denied")
    return folder


@contextlib.contextmanager
def run_lock(folder: str | os.PathLike) -> Iterator[Path]:
    """Hold an exclusive lock on run folder ``folder`` (created if missing) while the block runs.

    A ValueError naming the folder and the holder's pid if another process holds it, or if
    the folder cannot be created or written.
    """
    folder = writable_folder(folder, "the output folder")
    lock = folder / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o666)
    except OSError as error:
        if lock.is_symlink():
            raise ValueError(f"{lock} is a symbolic link: a lock file is never written through one; "
                             "remove it") from None
        raise ValueError(f"cannot write into the output folder {folder}: {error.strerror or error}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:  # a hard link would truncate another file
            raise ValueError(f"{lock} is not a regular file of its own (a device, a FIFO or a hard link); remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            raise ValueError(f"{folder} is in use by another latent-envs process (pid {holder}); "
                             "wait for it to end or use another output folder") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield folder
    finally:
        os.close(fd)


def safe_name(env_id: str) -> str:
    """A file name made from env id ``env_id``: its ``-v0`` suffix dropped, and every character
    other than letters, digits, ``.``, ``_`` and ``-`` (``/`` and ``:`` among them) replaced by ``_``."""
    name = re.sub(r"[^A-Za-z0-9._-]", "_", env_id.removesuffix("-v0"))
    return name if name.strip(".") else "_" + name


def read_json(path: str | os.PathLike, what: str) -> object:
    """The JSON value of file ``path``; a ValueError naming it (as ``what``) if it cannot be read or
    is not UTF-8 JSON (a hostile nesting depth included)."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: unreadable {what} ({getattr(error, 'strerror', None) or error})") from None
    return parse_json(text, f"{path}: {what}")


def parse_json(text: str, what: str) -> object:
    """``json.loads(text)``; a ValueError naming ``what`` if it is not JSON or nests too deeply
    for the parser."""
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as error:  # a JSONDecodeError, or an integer past Python's digit limit
        reason = "nested too deeply" if isinstance(error, RecursionError) else str(error)
        raise ValueError(f"{what} is corrupt ({reason})") from None


def read_rows(policies: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
    """``policies[rows]`` as float32, for any ``(N, P)`` array. From a read-only or shared
    ``np.memmap`` this is a view, and the pages of the earlier reads are handed back to the page
    cache first, so that a file of policies larger than memory streams through: the process holds
    the rows it is reading (which the caller copies), not the file."""
    out = np.asarray(policies[rows], dtype=np.float32)
    mapping = getattr(policies, "_mmap", None)  # np.memmap's mapping (shared by its views)
    if mapping is not None and getattr(policies, "mode", None) in ("r", "r+") and hasattr(mmap, "MADV_DONTNEED"):
        mapping.madvise(mmap.MADV_DONTNEED)  # clean shared pages: dropped from this process, kept in the file
    return out
