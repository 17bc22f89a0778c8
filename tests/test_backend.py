"""backend.init's settings: fast-math off by default and recorded; a bad value or a second,
different setting in the same process is refused with a line naming the field; `shutdown` ends
Taichi while Python runs, as the command line does at its end."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from taichi_swarm import backend, vector_width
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


def test_a_stale_lock_of_the_offline_cache_is_removed_and_a_fresh_one_kept(tmp_path):
    lock = tmp_path / "ticache.lock"
    assert backend.clear_stale_cache_lock(str(tmp_path)) is False  # no lock
    lock.touch()
    assert backend.clear_stale_cache_lock(str(tmp_path)) is False  # held now: Taichi's own
    assert lock.exists()
    old = lock.stat().st_mtime - backend.STALE_LOCK_S - 1
    os.utime(lock, (old, old))
    assert backend.clear_stale_cache_lock(str(tmp_path)) is True
    assert not lock.exists()


def test_init_raises_the_offline_cache_limit():
    """Taichi's default limit of its offline cache (100 MB, about 200 of our variants) made
    every process's exit delete a quarter of the cache while the suite ran; `init` sets ours."""
    import taichi as ti

    limit = ti.lang.impl.current_cfg().offline_cache_max_size_of_files
    assert limit == backend.CACHE_LIMIT_BYTES >= 10 * ti.lang.impl.default_cfg().__class__(
    ).offline_cache_max_size_of_files  # fmt: skip


def test_init_uses_the_cache_that_a_killed_process_left_locked(tmp_path):
    """A leftover lock (a process killed while it held it) made Taichi ignore its whole cache:
    no kernel was loaded from it or written to it. `init` removes it first, in the folder it
    uses (with a forced vector width, that width's own: `vector_width.cache_subfolder`)."""
    cache = tmp_path / "cache"
    width = backend.backend_info()["vector_width"]  # as this process: the same CPU and setting
    if width:
        cache = cache / vector_width.cache_subfolder(width)
    cache.mkdir(parents=True)
    (cache / "ticache.lock").touch()
    old = (cache / "ticache.lock").stat().st_mtime - 3600
    os.utime(cache / "ticache.lock", (old, old))
    code = """
        import taichi as ti
        from taichi_swarm import backend
        backend.init("cpu")

        @ti.kernel
        def twice(x: ti.f32) -> ti.f32:
            return 2.0 * x

        assert twice(1.5) == 3.0
        backend.shutdown()  # writes the cache
        print("ok")
    """
    (tmp_path / "kernel.py").write_text(textwrap.dedent(code))  # Taichi reads a kernel's file
    env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": str(tmp_path / "cache")}
    proc = subprocess.run([sys.executable, "kernel.py"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)  # fmt: skip
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr
    assert "Lock" not in proc.stderr, proc.stderr  # Taichi's "Lock ... failed" warnings
    assert not (cache / "ticache.lock").exists()
    assert list(cache.glob("*.tic")) and (cache / "ticache.tcb").exists()


def _hint_lines(line: str) -> list[str]:
    """Hints as Taichi's frontend draws them under a source line: spaces, carets, padding."""
    n = len(line)
    return [" " * a + "^" * (b - a) + " " * (n - b) for a in range(0, n, 7)
            for b in (a, a + 1, a + 13, n) if a <= b <= n]  # fmt: skip


def test_the_remembering_wrapper_wraps_as_textwrap_does():
    """`quicker_taichi_frontend`'s wrapper gives TextWrapper's lines for every line of the
    kernels' sources and the hints under them, and for the awkward cases."""
    root = Path(backend.__file__).parent / "sim"
    lines = [s for f in sorted(root.rglob("*.py")) for s in f.read_text().splitlines()]
    awkward = ["", " ", "    ", "x", "x   ", "   x", "\tx = 1", "a\x0bb", "x\x1c", "é = 1  ",
               "x\xa0", "y" * 80, "y" * 81, "word " * 40, "a-b-c " * 30, " " * 100]  # fmt: skip
    texts = lines + awkward + [h for s in lines[::40] + awkward for h in _hint_lines(s)]
    assert len(texts) > 5000
    for width in (80, 30):
        fresh = textwrap.TextWrapper(width=width)
        for text in texts + texts:  # the second time from memory
            assert backend.RememberingWrapper(width=width).wrap(text) == fresh.wrap(text), text
    indented = backend.RememberingWrapper(width=20, initial_indent="> ")
    assert indented.wrap("a b c " * 10) == textwrap.TextWrapper(20, initial_indent="> ").wrap(
        "a b c " * 10)  # fmt: skip


def _taichis_own_frontend(monkeypatch) -> None:
    """Taichi's frontend as it comes, for the rest of a test: every memo of `init` undone."""
    from taichi.lang import kernel_impl
    from taichi.lang.ast import ast_transformer_utils

    context = ast_transformer_utils.ASTTransformerContext
    monkeypatch.setattr(ast_transformer_utils, "TextWrapper", textwrap.TextWrapper)
    monkeypatch.setattr(context, "get_pos_info", context.get_pos_info.__wrapped__)
    for name in ("getsourcelines", "getsourcefile"):
        monkeypatch.setattr(kernel_impl, name, getattr(kernel_impl, name).__wrapped__)


def test_remembered_sources_are_inspects():
    """The source lines and file of every function in the simulating modules, asked twice (the
    second answer from memory), are Taichi's own; a caller's change to the lines stays its own."""
    import inspect

    from taichi.lang import _wrap_inspect

    import taichi_swarm.sim as sim_package

    lines = backend.remembering_source(_wrap_inspect.getsourcelines)
    file = backend.remembering_source(_wrap_inspect.getsourcefile)
    root = Path(sim_package.__file__).parent
    funcs = []
    for path in sorted(root.rglob("*.py")):
        name = "taichi_swarm." + ".".join(path.relative_to(root.parent).with_suffix("").parts)
        module = __import__(name.removesuffix(".__init__"), fromlist=["x"])
        funcs += [getattr(f, "func", f) for _, f in inspect.getmembers(module)
                  if inspect.isfunction(getattr(f, "func", f))]  # fmt: skip
    assert len(funcs) > 100
    for f in funcs + funcs:
        assert lines(f) == _wrap_inspect.getsourcelines(f)
        assert file(f) == _wrap_inspect.getsourcefile(f)
    got = lines(funcs[0])
    got[0].append("changed")
    assert lines(funcs[0]) == _wrap_inspect.getsourcelines(funcs[0])


def test_remembered_position_texts_are_taichis(monkeypatch):
    """While a kernel variant of the lanes kernel is built (unrolled loops, inlined `ti.func`s,
    blocks and statements over several lines), each position text the memo answers is the one
    Taichi's own `get_pos_info` writes, and most come from memory."""
    import numpy as np
    from taichi.lang.ast import ast_transformer_utils

    import taichi_swarm as ts

    context = ast_transformer_utils.ASTTransformerContext
    own = context.get_pos_info.__wrapped__
    memo = backend.remembering_pos_info(own)
    calls, wrong, seen = [0], [], set()

    def checked(self, node):
        calls[0] += 1
        ours, theirs = memo(self, node), own(self, node)
        seen.add(ours)
        if ours != theirs:
            wrong.append((ours, theirs))
        return theirs

    monkeypatch.setattr(context, "get_pos_info", checked)
    cfg = ts.SimConfig(n_robots=11, controller="paper", noise={}, heading_noise=0.05)  # unused
    sim = ts.Simulator(cfg, 2, kernel="lanes")  # elsewhere, so this process builds it here
    rng = np.random.default_rng(0)
    sim.set_controllers(rng.uniform(-2, 2, (2, cfg.genome_size)),
                        rng.uniform(-1, 1, cfg.reservoir_shape))  # fmt: skip
    sim.reset(np.arange(2))
    sim.run(steps=1, traces=True)
    assert calls[0] > 5000, calls  # the variant was built in this test
    assert not wrong, wrong[:3]
    assert len(seen) < calls[0] / 3  # the same texts again and again: what the memo is for


def test_init_installs_it_and_a_compile_error_reads_as_before(monkeypatch):
    """The conftest's `init` installed the memos; a kernel's compile error is the same text
    with Taichi's own frontend, source line and ^ hint included."""
    import taichi as ti
    from taichi.lang import kernel_impl
    from taichi.lang.ast import ast_transformer_utils

    assert ast_transformer_utils.TextWrapper is backend.RememberingWrapper
    assert kernel_impl.getsourcelines.__wrapped__ is not None
    assert ast_transformer_utils.ASTTransformerContext.get_pos_info.__wrapped__ is not None
    assert backend.quicker_taichi_frontend() is False  # installed once

    def error() -> str:
        @ti.kernel
        def broken():
            twice = undefined_name_here * 2.0  # noqa: F841, F821

        with pytest.raises(ti.TaichiCompilationError) as info:
            broken()
        return str(info.value)

    ours = error()
    _taichis_own_frontend(monkeypatch)
    theirs = error()
    assert ours == theirs
    assert "undefined_name_here * 2.0" in ours and "^" in ours
