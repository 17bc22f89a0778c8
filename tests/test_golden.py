"""Golden hashes (tests/golden/README.md): every kernel, mechanism family and optimiser gives
the bits recorded in tests/golden/hashes.json, on any CPU and thread count, as long as the
versions a case depends on are the recorded ones; under other versions the case is skipped
with one line naming them. `make golden` regenerates the file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from golden import cases

RECORDED = json.loads((Path(__file__).parent / "golden" / "hashes.json").read_text())


def test_every_case_is_recorded_and_every_record_is_a_case():
    assert set(RECORDED["cases"]) == set(cases.cases())
    for name, entry in RECORDED["cases"].items():
        assert set(entry["versions"]) == set(cases.depends(name)), name
        assert len(entry["sha256"]) == 64


@pytest.mark.parametrize("name", sorted(cases.cases()))
def test_golden_hash(name, arch):
    if arch != "cpu":
        pytest.skip("golden hashes are CPU results (a GPU agrees as a distribution)")
    entry = RECORDED["cases"][name]
    here = cases.versions()
    other = {k: (v, here[k]) for k, v in entry["versions"].items() if here[k] != v}
    if other:
        pytest.skip(
            f"{name}: recorded under "
            + ", ".join(f"{k} {was} (here {now})" for k, (was, now) in sorted(other.items()))
        )
    assert cases.compute(name) == entry["sha256"], (
        f"{name} changed under the recorded versions: a result moved; if on purpose, "
        "regenerate with `make golden` in a commit of its own that says why"
    )
