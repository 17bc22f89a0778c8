"""Golden hashes (tests/golden/README.md): every kernel, mechanism family and optimiser gives
the bits recorded in tests/golden/hashes.json, on any CPU and thread count, as long as the
versions a case depends on are the recorded ones; under other versions the case is skipped
with one line naming them. `make golden` regenerates the file."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import pytest
from golden import cases
from helpers import marked_line, started

RECORDED = json.loads((Path(__file__).parent / "golden" / "hashes.json").read_text())


def test_every_case_is_recorded_and_every_record_is_a_case():
    assert set(RECORDED["cases"]) == set(cases.cases())
    for name, entry in RECORDED["cases"].items():
        assert entry["records"], name
        for record in entry["records"]:
            assert set(record["versions"]) == set(cases.depends(name)), name
            assert len(record["sha256"]) == 64
        versions = [json.dumps(r["versions"], sort_keys=True) for r in entry["records"]]
        assert len(set(versions)) == len(versions), f"{name}: two records of one set of versions"


@functools.cache
def here(name: str) -> str:
    """The case's hash in this process (the session's Taichi, every core), computed once."""
    return cases.compute(name)


# every case in a fresh process with Taichi on one thread (cwd: the repository root)
ONE_THREAD = """
import json, sys
sys.path.insert(0, "tests")
from golden import cases
import taichi_swarm as ts
ts.init("cpu", cpu_threads=int(sys.argv[1]), fast_math=False)
print("SHA:" + json.dumps({name: cases.compute(name) for name in cases.cases()}), flush=True)
"""


def test_every_case_is_the_same_in_another_process_on_one_thread(arch):
    """The thread-count and cross-process check of every kernel, mechanism family and
    optimiser at once (one thread against this process's all cores), whatever the versions:
    each thread writes only its own swarm or robot, and the host draws every random number."""
    if arch != "cpu":
        pytest.skip("this process runs on a GPU backend: tests/sim/test_determinism.py compares")
    with started(ONE_THREAD, 1) as proc:  # it runs while this process computes its own
        mine = {name: here(name) for name in cases.cases()}
    other = json.loads(marked_line(proc, "SHA:"))
    assert sorted(other) == sorted(mine)
    differ = [name for name in sorted(other) if other[name] != mine[name]]
    assert not differ, f"one thread gives other bits: {differ}"


@pytest.mark.parametrize("name", sorted(cases.cases()))
def test_golden_hash(name, arch):
    if arch != "cpu":
        pytest.skip("golden hashes are CPU results (a GPU agrees as a distribution)")
    records = RECORDED["cases"][name]["records"]
    now = cases.versions()
    mine = {k: now[k] for k in cases.depends(name)}
    entry = next((r for r in records if r["versions"] == mine), None)
    if entry is None:
        other = {k: (v, now[k]) for k, v in records[0]["versions"].items() if now[k] != v}
        pytest.skip(
            f"{name}: recorded under "
            + ", ".join(f"{k} {was} (here {is_})" for k, (was, is_) in sorted(other.items()))
            + (f" and {len(records) - 1} other set(s) of versions" if len(records) > 1 else "")
        )
    assert here(name) == entry["sha256"], (
        f"{name} changed under the recorded versions: a result moved; if on purpose, "
        "regenerate with `make golden` in a commit of its own that says why"
    )
