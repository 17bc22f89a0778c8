"""vector_width: the width LLVM vectorises at where it does not know the CPU. The setting and its
one-line errors; the rule "auto" follows; the symbols found in Taichi's library; LLVM's remarks
left out of stderr; and in fresh processes, that a forced width reaches LLVM (its optimised IR),
changes no bit of a rollout and compiles into a cache folder of its own."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys

import pytest

from taichi_swarm import backend
from taichi_swarm import vector_width as vw
from taichi_swarm.config import FieldError

LINUX_X86 = sys.platform == "linux" and platform.machine() == "x86_64"


def test_setting_takes_the_argument_then_the_environment(monkeypatch):
    monkeypatch.delenv(vw.ENV, raising=False)
    assert vw.setting() == "auto"
    assert vw.setting(16) == 16 and vw.setting("8") == 8 and vw.setting("off") == "off"
    monkeypatch.setenv(vw.ENV, "4")
    assert vw.setting() == 4 and vw.setting("auto") == "auto"


@pytest.mark.parametrize("value", [12, "wide", 8.0, True])
def test_a_bad_width_is_one_line_naming_the_field(value, monkeypatch):
    with pytest.raises(FieldError, match=r"^vector_width: expected auto, off or one of 4, 8, 16"):
        vw.setting(value)
    monkeypatch.setenv(vw.ENV, str(value))
    with pytest.raises(FieldError, match=rf"^{vw.ENV}: expected auto, off or one of 4, 8, 16"):
        vw.setting()
    with pytest.raises(FieldError, match=r"^vector_width: "):  # before Taichi is touched
        backend.init("cpu", vector_width=value)


def test_auto_forces_only_where_llvm_does_not_know_the_cpu():
    assert vw.auto_width("generic", {"sse2", "avx", "avx2", "avx512f"}) == 16
    assert vw.auto_width("generic", {"sse2", "avx", "avx2"}) == 8
    assert vw.auto_width("generic", {"sse2", "sse4_2"}) is None  # no AVX2: SSE is what it has
    assert vw.auto_width("znver3", {"avx2"}) is None  # LLVM's cost model knows its vectors
    assert vw.auto_width("skylake-avx512", {"avx2", "avx512f"}) is None
    assert vw.auto_width(None, {"avx2"}) is None  # the name could not be read


def test_the_lanes_kernel_gets_the_widest_width_that_divides_its_lanes():
    assert [vw.lane_width(16, nc) for nc in (8, 16, 24, 32, 56, 64)] == [8, 16, 8, 16, 8, 16]
    assert [vw.lane_width(8, nc) for nc in (8, 16, 24)] == [8, 8, 8]
    assert vw.lane_width(4, 16) == 4
    assert [vw.default_width(w) for w in (4, 8, 16)] == [4, 8, 8]
    assert vw.cache_subfolder(16) == "llvm-vector-width-16"


def test_the_lanes_pad_to_16_where_the_widest_width_is_16(monkeypatch):
    for widest, multiple in ((None, 8), (4, 8), (8, 8), (16, 16)):
        monkeypatch.setitem(vw._state, "widest", widest)
        assert vw.lane_multiple() == multiple


def test_symbols_of_a_file_that_is_no_elf_are_none():
    assert vw._symbol_values(b"MZ not an ELF file at all" * 4, vw._SYMBOLS) is None


@pytest.mark.skipif(not LINUX_X86, reason="the symbols are read from Linux x86-64's library")
def test_llvm_names_this_cpu_through_taichis_own_library():
    at = vw._addresses()
    assert at is not None and set(at) == set(vw._SYMBOLS)
    name = vw.llvm_host_cpu()
    assert name and name.isascii() and " " not in name  # "generic", "znver3", "skylake", ...
    info = backend.backend_info()
    assert info["llvm_cpu"] == name
    assert info["vector_width"] == (vw.auto_width(name, vw.cpu_flags()) or 0) or os.environ.get(
        vw.ENV, "auto") != "auto"  # fmt: skip


def test_remarks_are_left_out_of_stderr_and_the_rest_kept(capfd):
    with vw.without_remarks():
        os.write(2, b"remark: <unknown>:0:0: loop not vectorized: call instruction cannot be "
                    b"vectorized\nkept line\n")  # fmt: skip
        os.write(2, b"remark: <unknown>:0:0: loop not vectorized: other\nremark: kept\n")
    os.write(2, b"after\n")
    assert capfd.readouterr().err == "kept line\nremark: kept\nafter\n"


def test_remarks_block_restores_stderr_when_it_raises(capfd):
    with pytest.raises(KeyboardInterrupt), vw.without_remarks():
        os.write(2, b"said before\n")
        raise KeyboardInterrupt
    os.write(2, b"then\n")
    assert capfd.readouterr().err == "said before\nthen\n"


CHILD = """
import hashlib, json, os, sys
import numpy as np
import taichi_swarm as ts
info = ts.init("cpu", vector_width=sys.argv[1], offline_cache_file_path=sys.argv[2],
               print_kernel_llvm_ir_optimized=sys.argv[1] != "off")
cfg = ts.SimConfig(n_robots=14, duration=2.0)
rng = np.random.default_rng(3)
sim = ts.Simulator(cfg, 3)
sim.reset(np.arange(3) + 7)
sim.set_controllers(rng.uniform(-2, 2, (3, cfg.genome_size)),
                    rng.uniform(-1, 1, (3, *cfg.reservoir_shape)))
out = sim.run(traces=True)
pos, head = sim.get_state()
digest = hashlib.sha256(b"".join(np.ascontiguousarray(a).tobytes()
                                 for a in (out.fitness, pos, head))).hexdigest()
print("OUT:" + json.dumps({"info": info, "digest": digest}), flush=True)
ts.shutdown()
"""


@pytest.mark.skipif(not LINUX_X86, reason="the option is set through Linux x86-64's library")
def test_a_forced_width_reaches_llvm_and_changes_no_bit(tmp_path):
    """N = 14 has 16 lanes: at width 16 its optimised IR holds <16 x float> vectors (Taichi's
    own choice, at most AVX2's 8 floats, never does); the rollout's bits are those of Taichi's
    own width; the code went to its own cache folder; and stderr holds no LLVM remark, though
    every kernel compiled anew."""
    runs = {}
    for width in ("16", "off"):
        cwd = tmp_path / width
        cwd.mkdir()
        proc = subprocess.run([sys.executable, "-c", CHILD, width, str(tmp_path / "cache")],
                              cwd=cwd, capture_output=True, text=True, timeout=600)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert "remark:" not in proc.stderr and "loop not vectorized" not in proc.stderr
        line = next(x for x in proc.stdout.splitlines() if x.startswith("OUT:"))
        runs[width] = json.loads(line[4:])
        runs[width]["ir"] = "".join(p.read_text() for p in cwd.glob("*.ll"))
    assert runs["16"]["info"]["vector_width"] == 16 and runs["off"]["info"]["vector_width"] == 0
    assert runs["16"]["digest"] == runs["off"]["digest"]
    assert "<16 x float>" in runs["16"]["ir"]
    assert (tmp_path / "cache" / "llvm-vector-width-16").is_dir()
