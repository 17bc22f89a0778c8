"""SIGINT and SIGTERM while the command line is still importing (docs/reliability.md): the first
thing `import taichi_swarm` does when the process is `taichi-swarm` or `python -m
taichi_swarm.cli`, so that a signal during the imports is one line and exit status 128 + its
number, not a KeyboardInterrupt traceback from the middle of an import. Nothing has been
written then. The command line installs its own handlers (`study.interrupts`) once it runs;
a library import (any other program) leaves the handlers alone. Imports nothing of the package.
"""

from __future__ import annotations

import os
import signal
import sys


def cli_starting(argv: list[str] | None = None) -> bool:
    """Whether this process is the command line: `python -m taichi_swarm.cli ...` or the
    `taichi-swarm` script (from the interpreter's own argv, set before any import)."""
    argv = list(getattr(sys, "orig_argv", []) if argv is None else argv)
    if "-m" in argv[:-1] and argv[argv.index("-m") + 1] == "taichi_swarm.cli":
        return True
    return len(argv) > 1 and os.path.basename(argv[1]) == "taichi-swarm"


def _interrupted(signum, frame) -> None:
    os.write(2, f"interrupted ({signal.Signals(signum).name}) while starting, before anything "
                "was written\n".encode())  # fmt: skip
    os._exit(128 + signum)


_DEFAULTS = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
_installed: dict = {}


def install() -> None:
    """The start-up handlers, for the command line only; a signal the process was started with
    ignored (nohup) stays ignored."""
    if not cli_starting():
        return
    for sig, default in _DEFAULTS.items():
        if signal.getsignal(sig) is default:
            signal.signal(sig, _interrupted)
            _installed[sig] = default


def uninstall() -> None:
    """The defaults back, as the command line takes over (`cli.main`)."""
    for sig, default in list(_installed.items()):
        if signal.getsignal(sig) is _interrupted:
            signal.signal(sig, default)
        del _installed[sig]
