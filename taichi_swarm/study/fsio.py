"""Files on disk: atomic writes, and every file-system error as one line that names the path.

`write_atomic(path, data)` writes the bytes to a temporary file beside `path`, fsyncs it and
renames it over `path`; on any failure (a full disk, a read-only file system, a directory in the
way, an interrupt) the temporary file is removed and `path` is as it was. Errors are `PathError`s
(a `FieldError` whose field is the path) that read "<path>: no space left on device": the
command line prints them as `error: <path>: ...` and exits with status 2. HDF5 files are built
in memory and written through `write_atomic` (`h5io.atomic_file`), so HDF5 itself never meets a
full disk: on one it prints raw text, leaks handles and can even crash the process.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
from collections.abc import Callable
from pathlib import Path

from ..config import FieldError, file_kind
from . import interrupts

REASONS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ENOTDIR: "not a directory",
    errno.EISDIR: "is a directory",
    errno.EFBIG: "file too large",
    errno.EIO: "input/output error",
    errno.ENOENT: "no such file or directory",
    errno.ENAMETOOLONG: "file name too long",
}
LOW_SPACE = 2**20  # bytes: a failed write with less than this left is a full disk


class PathError(FieldError):
    """A file or folder that cannot be read or written: field = its path, message = why
    ("no space left on device", "read-only file system", "is a directory", ...)."""

    def __init__(self, path: str | Path, message: str):
        super().__init__(str(path), message)
        self.path = Path(path)


class FileSystemError(PathError):
    """A PathError that the file system raised (a full disk, a read-only mount, a folder in the
    way), as opposed to a file whose contents are wrong."""


def error_number(exc: BaseException) -> int | None:
    """The errno of an OSError, or the one HDF5 names in its message ("errno = 28")."""
    number = getattr(exc, "errno", None)
    if isinstance(number, int) and number > 0:
        return number
    found = re.search(r"errno = (\d+)|\[Errno (\d+)\]", str(exc))
    return int(found.group(1) or found.group(2)) if found else None


def _existing(path: Path) -> Path:
    """path, or its nearest ancestor that exists."""
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def probe(path: str | Path) -> int | None:
    """Why writing at `path` may have failed, asking the file system: EROFS, ENOSPC, EACCES
    or None (for errors that name no errno, as HDF5's often do)."""
    where = _existing(Path(path))
    if where.is_file():
        where = where.parent
    try:
        st = os.statvfs(where)
    except OSError:
        return None
    if st.f_flag & os.ST_RDONLY:
        return errno.EROFS
    if st.f_bavail * st.f_frsize < LOW_SPACE or st.f_favail == 0:
        return errno.ENOSPC
    if not os.access(where, os.W_OK):
        return errno.EACCES
    return None


def reason(exc: BaseException, path: str | Path | None = None) -> str:
    """What went wrong, in a few words: "no space left on device", ..."""
    number = error_number(exc)
    if number is None and path is not None:
        number = probe(path)
    if number in REASONS:
        return REASONS[number]
    if number:
        text = os.strerror(number)
        return text[:1].lower() + text[1:]
    first = (getattr(exc, "strerror", None) or str(exc) or type(exc).__name__).splitlines()[0]
    return first[:200]


def path_error(exc: BaseException, path: str | Path) -> FileSystemError:
    """A PathError naming `path` (the file the caller meant to write, not its temporary copy)
    for exc; "not a directory" names the file that stands where a folder should be."""
    path = Path(path)
    number = error_number(exc)
    if number in (errno.ENOTDIR, errno.EEXIST):
        for parent in (path, *path.parents):
            if parent.exists() and not parent.is_dir():
                if parent == path:
                    return FileSystemError(path, "is a file, not a directory")
                return FileSystemError(path, f"{parent} is a file, not a directory")
    return FileSystemError(path, reason(exc, path))


def make_dirs(path: str | Path) -> Path:
    """mkdir -p, with a PathError naming the folder (and a file in its way)."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise path_error(exc, path) from None
    return path


def discard(path: str | Path) -> None:
    """Remove a file if it is there; never raises (clean-up after a failure)."""
    with contextlib.suppress(OSError):
        Path(path).unlink(missing_ok=True)


def temporary(path: Path) -> Path:
    """The temporary file of `path` while it is being written: `<name>.tmp` beside it."""
    return path.with_name(path.name + ".tmp")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view[: 1 << 22])
        view = view[n:]


def fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:  # some file systems cannot fsync a directory
        pass


def write_atomic(path: str | Path, data: bytes | str | Callable[[], bytes]) -> Path:
    """Write `data` (bytes, text as UTF-8, or a function returning the bytes) to `path`
    atomically: a temporary file beside it, fsynced, renamed over it. Interrupts (SIGINT,
    SIGTERM) wait until the rename is done or undone; any failure removes the temporary file,
    leaves `path` as it was and raises a PathError naming `path`."""
    path = Path(path)
    if callable(data):
        data = data()
    if isinstance(data, str):
        data = data.encode()
    make_dirs(path.parent)
    tmp = temporary(path)
    with interrupts.deferred():
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, data)
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, path)
        except OSError as exc:
            error = path_error(exc, path)  # before the clean-up frees the space
            discard(tmp)
            raise error from None
        except BaseException:
            discard(tmp)
            raise
        fsync_dir(path.parent)
    return path


def check_regular(path: str | Path) -> Path:
    """`path`, unless something other than a regular file stands there: then a PathError
    "not a regular file (a FIFO)", before anything opens it (opening a FIFO blocks until a
    writer comes, reading /dev/zero never ends). A missing file passes: its reader says so."""
    kind = file_kind(path)
    if kind not in (None, "missing") and not kind.startswith("unreadable"):
        raise PathError(path, f"not a regular file ({kind})")
    return Path(path)


def read_bytes(path: str | Path) -> bytes:
    check_regular(path)
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise path_error(exc, path) from None


def free_bytes(path: str | Path) -> int | None:
    """Bytes available to this user on the file system that holds `path`."""
    try:
        st = os.statvfs(_existing(Path(path)))
    except OSError:
        return None
    return st.f_bavail * st.f_frsize
