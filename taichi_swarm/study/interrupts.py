"""SIGINT and SIGTERM, treated alike (SIGTERM is what Slurm and `kill` send first).

`handling()` installs one handler for both, for as long as a command runs (the command line
wraps every command in it): the handler raises `Interrupted`, a KeyboardInterrupt, at once,
unless the process is inside a `deferred()` section (a commit and its rename, the start-up
imports and `ti.init`), where it notes the signal and raises when the section ends, so a
commit is done or undone but never half done and no temporary file is left. Outside
`handling()` (library use) `deferred()` changes nothing.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_state: dict = {"depth": 0, "pending": None, "received": None, "caught": False}


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived; `signum` says which."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)

    @property
    def exit_status(self) -> int:
        """128 + the signal's number (130 for SIGINT, 143 for SIGTERM), as a shell reports."""
        return 128 + self.signum


def _handler(signum, frame) -> None:
    if _state["received"] is None:
        _state["received"] = signum
    if _state["depth"] > 0:
        if _state["pending"] is None:
            _state["pending"] = signum
        return
    raise Interrupted(signum)


def received() -> int | None:
    """The first signal that arrived while `handling()` (None if none did)."""
    return _state["received"]


def check() -> None:
    """Raise `Interrupted` again if a signal arrived but its exception was swallowed: raised
    inside a finaliser or a weakref callback, Python prints "Exception ignored" and goes on.
    Called between generations, re-test conditions, chunks and figures."""
    if _state["received"] is not None and not _state["caught"] and _state["depth"] == 0:
        raise Interrupted(_state["received"])


def caught() -> int | None:
    """The command line has caught the interrupt (no `check` raises it again); its signal."""
    _state["caught"] = True
    return _state["received"]


@contextlib.contextmanager
def handling(program: bool = False):
    """Handle SIGINT and SIGTERM alike until the block ends (then the old handlers return).
    A signal that the process was started with ignored (nohup, `&` in some shells) stays
    ignored. With `program` (the command line run as a program), the block may set
    `box["exit_status"]`; after it, a signal that arrives while Python shuts down (Taichi's exit
    hooks) ends the process at once with that status: the command's work is done."""
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in SIGNALS:
            old = signal.getsignal(sig)
            if old is not signal.SIG_IGN:
                previous[sig] = old
                signal.signal(sig, _handler)
    _state.update(depth=0, pending=None, received=None, caught=False)
    box: dict = {"exit_status": None}
    hook = sys.unraisablehook

    def quiet(unraisable):  # an Interrupted raised in a finaliser: `check` raises it again
        if not isinstance(unraisable.exc_value, Interrupted):
            hook(unraisable)

    sys.unraisablehook = quiet
    try:
        yield box
    finally:
        sys.unraisablehook = hook
        status = box["exit_status"]
        for sig, old in previous.items():
            signal.signal(sig, old if not program or status is None else _exit_with(status))
        _state.update(depth=0, pending=None)


def finished() -> None:
    """The command is done: a signal from here to the end of `handling()` is noted only."""
    _state["depth"] += 1


def _exit_with(status: int):
    def handler(signum, frame):
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(status)

    return handler


@contextlib.contextmanager
def deferred():
    """A section that a signal does not cut short: it is raised as `Interrupted` when the
    section ends (the outermost one, when nested), unless the section fails anyway."""
    _state["depth"] += 1
    try:
        yield
    finally:
        _state["depth"] -= 1
    if _state["depth"] == 0 and _state["pending"] is not None:
        signum, _state["pending"] = _state["pending"], None
        raise Interrupted(signum)
