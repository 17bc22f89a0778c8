"""h5io: atomic HDF5 writes, dimension scales, provenance and the one commit lookup."""

from __future__ import annotations

import re

import h5py
import numpy as np
import pytest

from taichi_swarm import backend
from taichi_swarm.study import h5io


def test_atomic_file_replaces_only_on_success(tmp_path):
    path = tmp_path / "sub" / "f.h5"
    with h5io.atomic_file(path) as f:
        f.attrs["v"] = 1
    with pytest.raises(RuntimeError), h5io.atomic_file(path, "a") as f:
        f.attrs["v"] = 2
        raise RuntimeError("crash mid-edit")
    with h5py.File(path, "r") as f:
        assert f.attrs["v"] == 1  # the failed edit left the file as it was
    assert not path.with_name("f.h5.tmp").exists()  # and no temporary file behind
    with h5io.atomic_file(path, "a") as f:
        f.attrs["v"] = 3
    with h5py.File(path, "r") as f:
        assert f.attrs["v"] == 3


def test_write_array_attaches_named_dimensions(tmp_path):
    with h5io.atomic_file(tmp_path / "f.h5") as f:
        ds = h5io.write_array(f, "x", np.zeros((2, 3)), ("a", "b"))
        assert [ds.dims[i][0].name for i in range(2)] == ["/a", "/b"]
        assert list(f["b"][()]) == [0, 1, 2]


def test_git_info_and_the_override(monkeypatch):
    info = h5io.git_info()
    assert info["git_commit"] == "unknown" or re.fullmatch("[0-9a-f]{40}", info["git_commit"])
    monkeypatch.setenv("TAICHI_SWARM_COMMIT", "abc1234")
    assert h5io.git_info() == {"git_commit": "abc1234", "git_dirty": False}
    assert h5io.short_commit() == "abc1234"


def test_short_commit_shortens_a_sha(monkeypatch):
    monkeypatch.setattr(h5io, "git_info", lambda: {"git_commit": "f" * 40, "git_dirty": True})
    assert h5io.short_commit() == "fffffff-dirty"


def test_provenance_names_the_backend_that_ran():
    p = h5io.provenance(backend.backend_info())
    assert p["backend_arch"] == backend.backend_info()["arch"]
    assert {"taichi_version", "numpy_version", "hdf5_version", "git_commit"} <= set(p)


def test_provenance_records_the_fast_math_setting():
    info = backend.backend_info()
    assert info["fast_math"] is False  # the default: results the same on every CPU
    assert h5io.provenance(info)["backend_fast_math"] is False
    assert h5io.provenance({**info, "fast_math": True})["backend_fast_math"] is True


def test_labels_of_falls_back_to_the_tables(tmp_path):
    """A dataset is looked up by its path, then its name in the writer's table, then in the
    shared one; a file without the attributes reads the tables' labels."""
    table = {
        "x": ("an x", "m"),
        "g/y": ("the y of g", "s"),
        "note": ("a note", ""),
        "z": ("z", "1"),
    }
    path = tmp_path / "f.h5"
    with h5io.atomic_file(path) as f:
        g = f.create_group("g")
        h5io.write_array(g, "x", np.zeros(3), ("robot",))
        h5io.write_array(g, "y", np.zeros(3), ("robot",))
        h5io.write_array(g, "z", np.zeros(1), ("axis0",))
        g["note"] = "text"
        h5io.label_datasets(f, table)
    with h5py.File(path, "r") as f:
        assert (f["g/x"].attrs["long_name"], f["g/x"].attrs["units"]) == ("an x", "m")
        assert f["g/y"].attrs["units"] == "s" and f["g/robot"].attrs["long_name"] == "robot index"
        assert f["g/axis0"].attrs["long_name"] == "fixed-array axis 0"
        assert "units" not in f["g/note"].attrs  # text has no units
        labels = h5io.labels_of(f["g"], ["x", "note", "time"], {**table, "time": ("t", "s")})
    assert labels == {"x": {"long_name": "an x", "units": "m"}, "note": {"long_name": "a note"},
                      "time": {"long_name": "t", "units": "s"}}  # fmt: skip
    with h5py.File(path, "a") as f:  # written before the labels
        del f["g/x"].attrs["long_name"], f["g/x"].attrs["units"]
        assert h5io.labels_of(f["g"], ["x"], table) == {"x": {"long_name": "an x", "units": "m"}}


def test_runlog_page_lists_every_label():
    """docs/runlog.md's Labels tables name every entry of every table, with its units."""
    from pathlib import Path

    from taichi_swarm.study import adaptive, behaviour, ratios, robustness, rundir, runlog

    tables = {"h5io.SHARED_LABELS": h5io.SHARED_LABELS, "runlog.VARIABLE_ATTRS":
              runlog.VARIABLE_ATTRS, "rundir.RETEST_VARIABLES": rundir.RETEST_VARIABLES,
              "behaviour.VARIABLES": behaviour.VARIABLES, "robustness.VARIABLES":
              robustness.VARIABLES, "ratios.VARIABLES": ratios.VARIABLES,
              "adaptive.VARIABLES": adaptive.VARIABLES}  # fmt: skip
    page = (Path(__file__).resolve().parents[2] / "docs" / "runlog.md").read_text()
    labels = page.split("\n## Labels")[1].split("\n## ")[0]
    for section in labels.split("\n### ")[1:]:
        (source,) = [name for name in tables if f"`{name}`" in section.splitlines()[0]]
        rows = {}
        for line in section.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if line.startswith("| `"):
                for name in re.findall(r"`([^`]+)`", cells[0]):
                    rows[name] = "" if cells[1] == "—" else cells[1]
        want = {name: units for name, (_, units) in tables.pop(source).items()}
        assert {n: u for n, u in rows.items() if n != "axis<k>"} == want, source
    assert not tables, f"no section for {list(tables)}"
