"""Atomic file writes: the one way gcnet writes a file.

A writer opens a temporary file in the target's own folder (so the rename stays on one file
system), writes it, flushes and fsyncs it, then renames it over the target: a reader sees the
old file or the whole new one, never a truncated mix, and a write that fails (disk full, a
killed process, a writer's own error) leaves the old file exactly as it was. Every OSError
raised while writing names the target path (``[Errno 28] No space left on device`` alone says
nothing about which file).

Also here: :func:`same_file`, the test that keeps an output off an input.
"""

from __future__ import annotations

import contextlib
import errno
import os
import secrets
import stat
from pathlib import Path
from typing import Iterator

__all__ = ["atomic_path", "atomic_open", "write_bytes", "write_text", "same_file", "probe_writable"]


def _temp_name(path: Path, suffix: str) -> Path:
    # Hidden and unique: two writers of one target never share a temporary file.
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")


def _named(exc: OSError, path: Path) -> OSError:
    """``exc`` with ``path`` as its file name (the target, not the temporary file)."""
    if exc.errno is None:
        return OSError(f"{path}: {exc}")
    return type(exc)(exc.errno, exc.strerror or os.strerror(exc.errno), str(path))


def _create(path: Path, suffix: str = ".tmp") -> tuple[Path, int]:
    """A new temporary file next to ``path``: (its path, an open descriptor); the mode of an
    existing target is kept, a new file gets the umask's (as ``open(path, "w")`` would)."""
    for _ in range(8):
        tmp = _temp_name(path, suffix)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
        except FileExistsError:
            continue
        try:
            os.chmod(tmp, stat.S_IMODE(os.stat(path).st_mode))
        except OSError:
            pass  # no target yet (or not ours to stat): the umask's mode stays
        return tmp, fd
    raise FileExistsError(errno.EEXIST, "could not create a temporary file", str(path))


def _fsync_folder(folder: Path) -> None:
    # The rename itself is durable only once the folder's entry is on disk.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems refuse fsync on a folder; the data itself is synced
    finally:
        os.close(fd)


def _commit(tmp: Path, path: Path) -> None:
    os.replace(tmp, path)
    _fsync_folder(path.parent)


@contextlib.contextmanager
def _staged(path: Path, suffix: str) -> Iterator[tuple[Path, int]]:
    """(temporary path, its open descriptor) next to ``path``; the caller writes and closes the
    descriptor, then on a clean exit the file is synced and renamed over ``path``; on an
    exception it is removed. Every OSError names ``path``. A symbolic link is written through
    (its target replaced, the link kept), as ``open(path, "w")`` would."""
    if path.is_symlink():
        path = Path(os.path.realpath(path))
    try:
        tmp, fd = _create(path, suffix)
    except OSError as exc:
        raise _named(exc, path) from None
    committed = False
    try:
        yield tmp, fd
        synced = os.open(tmp, os.O_RDONLY)  # fsync through any descriptor flushes the file's data
        try:
            os.fsync(synced)
        finally:
            os.close(synced)
        _commit(tmp, path)
        committed = True
    except OSError as exc:
        raise _named(exc, path) from None
    finally:
        if not committed:
            with contextlib.suppress(OSError):
                os.unlink(tmp)


@contextlib.contextmanager
def atomic_open(path, mode: str = "wb", encoding: str | None = None, newline: str | None = None) -> Iterator:
    """A file object to write ``path`` through; on a clean exit it is synced and renamed over
    ``path``, on an exception the temporary file is removed and ``path`` is untouched.

    ``mode`` is "wb" or "w" (text, with ``encoding``). OSErrors name ``path``.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with _staged(Path(os.fspath(path)), ".tmp") as (_, fd):
        with os.fdopen(fd, mode, encoding=encoding, newline=newline) if mode == "w" else os.fdopen(fd, mode) as f:
            yield f


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """A temporary path next to ``path`` for writers that want a file name (matplotlib's
    savefig, torch.save): whatever is written there is synced and renamed over ``path`` on a
    clean exit, removed on an exception. The temporary name keeps ``path``'s extension, which
    such writers read as the format."""
    path = Path(os.fspath(path))
    with _staged(path, ".tmp" + path.suffix) as (tmp, fd):
        os.close(fd)
        yield tmp


def write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)


def write_text(path, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (no newline translation)."""
    with atomic_open(path, "w", encoding=encoding, newline="") as f:
        f.write(text)


def same_file(a, b) -> bool:
    """Whether the paths ``a`` and ``b`` name one file: the same resolved path (symbolic links
    followed, so a file not yet written compares too), or one inode (hard links)."""
    a, b = os.fspath(a), os.fspath(b)
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def probe_writable(path) -> str | None:
    """Why ``path`` cannot be written atomically (None when it can): checked by creating and
    removing a temporary file in its folder, which is what the real write will do."""
    path = Path(os.fspath(path))
    if path.is_symlink():  # written through, as _staged does
        path = Path(os.path.realpath(path))
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        return f"the folder {os.path.abspath(folder)} does not exist"
    if path.is_dir():
        return "it is a folder"
    if path.exists() and not path.is_file():
        return "it exists and is not a regular file"
    try:
        tmp, fd = _create(path)
    except OSError as exc:
        return f"cannot write in {os.path.abspath(folder)} ({exc.strerror or exc})"
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)
    return None
