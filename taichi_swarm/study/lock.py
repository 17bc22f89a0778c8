"""One writer per experiment directory: `experiment_lock(runs/x, "evolve")`.

Every command that writes into an experiment directory (evolve, its resume and overwrite,
summary, the re-tests and the report when they write there; calibrate in its --out) holds
`runs/x/experiment.lock` for as long as it runs: an exclusive `flock` on that file, which the
kernel releases when the process ends, however it ends, and the owner's pid, host, start time
and command written in it.
A second writer refuses at once, naming the first:

    error: runs/x: in use by pid 4242 on this host since 2025-01-01T10:00:00+00:00
    (taichi-swarm evolve); wait for it to finish or stop it

A lock file whose owner is gone (a SIGKILL, a power cut) is stale: on this host the flock is
free, so it is taken over with a one-line warning naming the dead owner. A lock file written on
another host cannot be judged from here (flock does not reach across every network file
system), so it is refused with a line saying which file to remove if that process is gone.
The lock is re-entrant within a process, and its file is removed when it is released (with the
directory, if the lock made it and it is empty). Each holder also writes a random `token`: a
cluster's work units, which run in other processes, check `owner(directory)["token"]` before every
commit (`study.cluster`), so they write only while their driver holds the lock.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import fcntl
import json
import os
import secrets
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

from . import fsio, interrupts

LOCK_FILE = "experiment.lock"


@dataclass
class _Lock:
    fd: int
    path: Path
    directory: Path
    made_directory: bool
    depth: int = 1


_held: dict[str, _Lock] = {}


def _key(directory: Path) -> str:
    return os.path.realpath(directory)


def holds(directory: str | Path) -> bool:
    """Whether this process holds the lock of `directory`."""
    return _key(Path(directory)) in _held


def _owner(fd: int, wait: float = 0.0) -> dict:
    """The owner a lock file names ({} if none or unreadable); a holder writes its name right
    after it locks, so a refused process waits up to `wait` seconds for it."""
    deadline = time.monotonic() + wait
    while True:
        try:
            text = os.pread(fd, 4096, 0)
            if text:
                return json.loads(text)
        except (OSError, ValueError):
            return {}
        if time.monotonic() >= deadline:
            return {}
        time.sleep(0.01)


def _pid_runs(pid) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError, TypeError, OSError):
        return True
    return True


def describe(owner: dict) -> str:
    """'pid 4242 on this host since 2025-01-01T10:00:00+00:00 (taichi-swarm evolve)'."""
    if not owner:
        return "another process (its lock file names no owner)"
    host = owner.get("host")
    where = "this host" if host == socket.gethostname() else f"host {host}"
    return (f"pid {owner.get('pid')} on {where} since {owner.get('since')} "
            f"(taichi-swarm {owner.get('command')})")  # fmt: skip


def _acquire(directory: Path, command: str) -> _Lock:
    made = not directory.exists()
    path = directory / LOCK_FILE
    for _ in range(50):
        fsio.make_dirs(directory)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except FileNotFoundError:  # its directory was removed meanwhile: again
            continue
        except OSError as exc:
            raise fsio.path_error(exc, path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            busy = exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN)
            owner = _owner(fd, wait=2.0) if busy else None
            os.close(fd)
            if owner is None:
                raise fsio.PathError(path, f"cannot be locked ({fsio.reason(exc)})") from None
            raise fsio.PathError(directory, f"in use by {describe(owner)}; wait for it to "
                                 "finish or stop it") from None  # fmt: skip
        try:  # still the file at `path`? (its owner may have removed it before we locked)
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    else:
        raise fsio.PathError(path, "cannot be locked (it keeps changing)")
    lock = _Lock(fd, path, directory, made)
    owner = _owner(fd)
    if owner:
        if owner.get("host") != socket.gethostname():
            _release(lock, remove=False)
            raise fsio.PathError(directory, f"locked by {describe(owner)}; this host cannot "
                                 f"tell whether that process still runs: if it does not, remove "
                                 f"{path}")  # fmt: skip
        reused = " (its pid now belongs to another process)" if _pid_runs(owner.get("pid")) else ""
        warnings.warn(f"{directory}: taking over the stale lock of {describe(owner)}, which no "
                      f"longer runs{reused}", stacklevel=3)  # fmt: skip
    me = {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
          "since": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
          "token": secrets.token_hex(16)}  # fmt: skip
    with contextlib.suppress(OSError):  # the name is for people; the flock is the lock
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(me).encode(), 0)
    return lock


def _release(lock: _Lock, remove: bool = True) -> None:
    with interrupts.deferred():
        if remove:
            with contextlib.suppress(OSError):
                if os.stat(lock.path).st_ino == os.fstat(lock.fd).st_ino:
                    os.unlink(lock.path)
        os.close(lock.fd)
        if remove and lock.made_directory:
            with contextlib.suppress(OSError):
                lock.directory.rmdir()  # only if empty: the lock made it, nothing came of it


@contextlib.contextmanager
def experiment_lock(directory: str | Path, command: str):
    """Hold the lock of `directory` (made if missing) for the block; a PathError at once
    if another process holds it (see the module docstring)."""
    directory = Path(directory)
    key = _key(directory)
    if key in _held:
        _held[key].depth += 1
        try:
            yield
        finally:
            _held[key].depth -= 1
        return
    try:
        with interrupts.deferred():
            lock = _held[key] = _acquire(directory, command)
    except BaseException:  # a signal while it was taken: give it back at once
        if key in _held:
            _release(_held.pop(key))
        raise
    try:
        yield
    finally:
        del _held[key]
        _release(lock)


def owner(directory: str | Path) -> dict:
    """The holder that `directory`'s lock file names now ({} if none, or unreadable): read
    without locking, from any process or host that sees the directory."""
    try:
        return json.loads(fsio.read_bytes(Path(directory) / LOCK_FILE) or b"{}")
    except (OSError, ValueError):
        return {}


def held_token(directory: str | Path) -> str:
    """The token of the lock this process holds on `directory` (KeyError if it holds none)."""
    return _owner(_held[_key(Path(directory))].fd).get("token", "")


def inside(path: str | Path, directory: str | Path) -> bool:
    """Whether `path` lies inside `directory` (both resolved)."""
    try:
        Path(os.path.realpath(path)).relative_to(os.path.realpath(directory))
    except ValueError:
        return False
    return True
