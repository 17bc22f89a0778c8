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
