"""_startup.py: a signal while the command line imports is one line, and only the command line
gets the start-up handlers (a library import leaves the program's handlers alone)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from taichi_swarm import _startup


@pytest.mark.parametrize(
    "argv, cli",
    [(["python", "-m", "taichi_swarm.cli", "evolve"], True),
     (["python", "/venv/bin/taichi-swarm", "report", "x"], True),
     (["python", "-m", "pytest"], False), (["python", "script.py"], False), (["python"], False),
     (["python", "-m"], False)],
)  # fmt: skip
def test_only_the_command_line_counts(argv, cli):
    assert _startup.cli_starting(argv) is cli


def test_a_library_import_leaves_the_handlers_alone():
    code = ("import signal, taichi_swarm; "
            "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler, "
            "signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert out.split() == ["True", "True"]


def test_the_command_line_hands_over_to_its_own_handlers():
    code = ("import signal, sys; sys.orig_argv = ['python', '-m', 'taichi_swarm.cli']; "
            "import taichi_swarm._startup as s; s.install(); "
            "a = signal.getsignal(signal.SIGINT) is s._interrupted; s.uninstall(); "
            "print(a, signal.getsignal(signal.SIGINT) is signal.default_int_handler)")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout
    assert out.split() == ["True", "True"]


@pytest.mark.parametrize("sig, delay", [(signal.SIGINT, 0.06), (signal.SIGTERM, 0.1),
                                        (signal.SIGINT, 0.15)])  # fmt: skip
def test_a_signal_during_the_imports_is_one_line(sig, delay):
    """Sent at once, the signal lands in the interpreter's start, the imports or the command:
    never a traceback."""
    argv = [sys.executable, "-m", "taichi_swarm.cli", "--help"]
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    frames = [ln for ln in err.splitlines() if ln.strip().startswith("File ")]
    if err.startswith("Fatal Python error: init_") or (
        frames and all("<frozen " in ln for ln in frames)
    ):
        return  # in the interpreter's own start, before any of the package ran
    assert "Traceback" not in err, err
    assert proc.returncode in (0, 128 + sig, -sig), (proc.returncode, err)
