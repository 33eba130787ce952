"""Output files written whole or not at all.

Every file a command writes goes through :func:`atomic_outputs`: the content is written to a
hidden temporary file in the target's own folder (``.NAME.XXXXXX.tmp``), flushed and fsynced, and
renamed over the target only when every file of the group is complete. A failed or interrupted
run (bad input, a full disk, Ctrl-C) removes its temporary files and leaves the targets as they
were; two runs writing the same target each rename their own complete file, so the last one wins
and the file is never a mixture. A target that exists but is not a regular file (``/dev/null``, a
FIFO) cannot be replaced and is written in place.

:func:`check_output_path` refuses, before any work, a path that cannot be written: a folder, a
path under a regular file, a folder without write permission.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from fglocal.errors import InputError


def check_output_path(path: str | os.PathLike, option: str = "output") -> Path:
    """``path`` as a Path, or one line naming ``option`` when it cannot be written as a file.

    The nearest existing ancestor folder must be a writable folder (missing folders are created
    when writing)."""
    text = os.fspath(path) if isinstance(path, (str, os.PathLike)) else None
    if not isinstance(text, str) or text.strip() == "":
        raise InputError(f"{option} is {'empty' if isinstance(text, str) else type(path).__name__}; give a file name")
    target = Path(text)
    if target.is_dir() or text.endswith(("/", "\\")):
        raise InputError(f"{option} {text}: is a directory; give a file name inside it")
    if target.exists() and not os.access(target, os.W_OK):
        raise InputError(f"{option} {text}: permission denied; give a file you may write, or change its permissions")
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{option} {text}: {parent} is a file, not a folder; give a path inside a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{option} {text}: folder {parent} is not writable (permission denied); give another folder")
    return target


def write_error(path: str | os.PathLike, exc: OSError) -> InputError:
    """The one-line error of a failed write of ``path``."""
    reason = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        hint = "free some space and run again; the previous file, if any, is unchanged"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        hint = "give a file in a folder you may write"
    else:
        hint = "check the path; the previous file, if any, is unchanged"
    return InputError(f"{os.fspath(path)}: cannot write ({reason}); {hint}")


def _new_file_mode() -> int:
    """The mode ``open(path, 'w')`` would give a new file (0o666 less the umask)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


class _Pending:
    """One target and its temporary file (None when written in place)."""

    def __init__(self, target: Path, mode: str, encoding: str | None, newline: str | None):
        target = Path(os.path.realpath(target)) if target.is_symlink() else target
        self.target, self.temp = target, None
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            existing = target.stat() if target.exists() else None
            if existing is not None and not stat.S_ISREG(existing.st_mode):
                self.handle: IO[Any] = open(target, mode, encoding=encoding, newline=newline)  # a device or FIFO: in place
                return
            fd, temp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
            self.temp = Path(temp)
            os.chmod(fd, stat.S_IMODE(existing.st_mode) if existing is not None else _new_file_mode())
            self.handle = os.fdopen(fd, mode, encoding=encoding, newline=newline)
        except OSError as exc:
            self.discard()
            raise write_error(target, exc) from None

    def finish(self) -> None:
        """Flush, fsync and close (still under the temporary name)."""
        try:
            self.handle.flush()
            if self.temp is not None:
                os.fsync(self.handle.fileno())
            self.handle.close()
        except OSError as exc:
            raise write_error(self.target, exc) from None

    def commit(self) -> None:
        if self.temp is None:
            return
        try:
            os.replace(self.temp, self.target)
        except OSError as exc:
            raise write_error(self.target, exc) from None
        self.temp = None
        _fsync_folder(self.target.parent)

    def discard(self) -> None:
        handle = getattr(self, "handle", None)
        if handle is not None:
            try:
                handle.close()
            except OSError:
                pass
        if self.temp is not None:
            try:
                self.temp.unlink()
            except OSError:
                pass
            self.temp = None


def _fsync_folder(folder: Path) -> None:
    """Make the rename durable (best effort: not every file system lets a folder be fsynced)."""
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


@contextmanager
def atomic_outputs(paths: Sequence[str | os.PathLike], mode: str = "w", encoding: str | None = None,
                   newline: str | None = None) -> Iterator[list[IO[Any]]]:
    """Open every path of ``paths`` for writing as a temporary file beside it; on a normal exit
    all are flushed, fsynced and then renamed into place; on any exception (an OSError becomes a
    one-line :class:`InputError`) every temporary file is removed and the targets are untouched."""
    if "b" not in mode and encoding is None:
        encoding = "utf-8"
    pending: list[_Pending] = []
    try:
        for path in paths:
            pending.append(_Pending(Path(path), mode, encoding, newline))
        try:
            yield [p.handle for p in pending]
        except OSError as exc:  # a write to one of the handles failed (a full disk): name the target
            temps = {str(p.temp) for p in pending}
            if isinstance(exc, BrokenPipeError) or (exc.filename is not None and str(exc.filename) not in temps):
                raise
            raise write_error(", ".join(str(p.target) for p in pending), exc) from None
        for p in pending:
            p.finish()
        for p in pending:
            p.commit()
    finally:
        for p in pending:
            p.discard()


@contextmanager
def atomic_output(path: str | os.PathLike, mode: str = "w", encoding: str | None = None, newline: str | None = None) -> Iterator[IO[Any]]:
    """:func:`atomic_outputs` for one file: ``with atomic_output(path) as handle: handle.write(...)``."""
    with atomic_outputs([path], mode, encoding, newline) as (handle,):
        yield handle


class AtomicFile:
    """A text file streamed under a temporary name and renamed over ``path`` by :meth:`commit`;
    :meth:`discard` (a no-op after the commit) removes it. For writers that stream as they go
    (``fglocal track --jsonl``): ``write`` and ``flush`` raise one-line :class:`InputError`s."""

    def __init__(self, path: str | os.PathLike):
        self._pending = _Pending(Path(path), "w", "utf-8", None)
        self.path = self._pending.target

    def write(self, text: str) -> None:
        try:
            self._pending.handle.write(text)
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def flush(self) -> None:
        try:
            self._pending.handle.flush()
        except OSError as exc:
            raise write_error(self.path, exc) from None

    def commit(self) -> None:
        self._pending.finish()
        self._pending.commit()

    def discard(self) -> None:
        self._pending.discard()


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` by ``text`` (UTF-8), whole or not at all."""
    with atomic_output(path) as handle:
        handle.write(text)
