"""backend.init's settings: fast-math off by default and recorded; a bad value or a second,
different setting in the same process is refused with a line naming the field; `shutdown` ends
Taichi while Python runs, as the command line does at its end."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from taichi_swarm import backend
from taichi_swarm.config import FieldError


def test_fast_math_is_off_by_default_and_reported():
    assert backend.fast_math() is False
    assert backend.backend_info()["fast_math"] is False


def test_bad_or_other_fast_math_is_refused():
    with pytest.raises(FieldError, match=r"^fast_math: expected true or false"):
        backend.init("cpu", fast_math="yes")
    with pytest.raises(RuntimeError, match=r"^fast_math: Taichi already runs with fast_math"):
        backend.ensure_init("cpu", fast_math=True)
    backend.ensure_init("cpu", fast_math=False)  # the setting that runs: fine


def _python(code: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd,
                          capture_output=True, text=True, timeout=600)  # fmt: skip


def test_shutdown_ends_taichi_before_python_does(tmp_path):
    """After `shutdown`, Taichi's program is gone while Python still runs (not left to the
    garbage collector of the interpreter's exit), and neither `init` nor `ensure_init` starts it
    again."""
    proc = _python("""
        import pytest
        import taichi.lang.impl as impl
        from taichi_swarm import backend
        backend.shutdown()  # before init: nothing to end
        backend.init("cpu")
        assert impl.get_runtime().prog is not None
        backend.shutdown()
        assert impl.get_runtime().prog is None
        backend.shutdown()  # a second time: nothing
        for start in (lambda: backend.init("cpu"), lambda: backend.ensure_init("cpu")):
            with pytest.raises(RuntimeError, match="Taichi was shut down in this process"):
                start()
        print("ok")
    """, tmp_path)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr


def test_the_program_ends_taichi_itself(tmp_path):
    """The command line run as the program (argv None) has ended Taichi when `main` returns,
    after a command that ran kernels."""
    proc = _python("""
        import sys
        import taichi.lang.impl as impl
        from taichi_swarm import cli
        sys.argv = ["taichi-swarm", "evolve", "--population", "4", "--generations", "1",
                    "--duration", "1", "--runs", "1", "--arena", "10", "--quiet",
                    "--out", "exp"]
        status = cli.main()
        assert status == 0 and impl.get_runtime().prog is None, status
        print("ok")
    """, tmp_path)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr
