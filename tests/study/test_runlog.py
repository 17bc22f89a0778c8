"""runlog: the run file's life cycle (create, append, truncate, complete) and its readers."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from taichi_swarm.study import runlog

P, G, R = 3, 4, 2


def row(g: int) -> dict:
    rng = np.random.default_rng(g)
    return {
        "candidates": rng.normal(size=(P, G)), "candidate_fitness": rng.random((P, R)),
        "seeds": rng.integers(0, 2**63, (P, R), dtype=np.uint64),
        "population": rng.normal(size=(P, G)), "population_fitness": rng.random(P),
        "best_fitness": float(g), "best_genome": np.full(G, g, float), "evaluation_seconds": 0.1,
    }  # fmt: skip


@pytest.fixture
def run_file(tmp_path):
    path = tmp_path / "arena10" / "run0.h5"
    runlog.create(path, attrs={"run": 0, "sim_config_json": "{}"}, reservoir=np.eye(9),
                  population=P, genes=G, repetitions=R)  # fmt: skip
    return path


def test_a_new_file_has_no_generation(run_file):
    data = runlog.read_run(run_file)
    assert data["generations"] == 0 and data["attrs"]["status"] == "running"
    assert data["candidates"].shape == (0, P, G) and np.array_equal(data["reservoir"], np.eye(9))


def test_append_truncate_and_complete(run_file):
    for g in range(3):
        runlog.append_generation(run_file, row(g), {"state": g}, g)
    data = runlog.read_run(run_file)
    assert data["generations"] == 3 and data["rng_state"] == [{"state": 0}, {"state": 1},
                                                              {"state": 2}]  # fmt: skip
    assert np.array_equal(data["candidates"][1], row(1)["candidates"])
    assert np.array_equal(data["seeds"][2], row(2)["seeds"])
    with h5py.File(run_file, "r") as f:  # the checkpoint is the last generation
        assert f["checkpoint"].attrs["generation"] == 3
        assert np.array_equal(f["checkpoint/population"][()], row(2)["population"])
    with pytest.raises(RuntimeError, match="holds 3 generations, cannot append 5"):
        runlog.append_generation(run_file, row(5), {}, 5)
    runlog.truncate(run_file, 2)
    data = runlog.read_run(run_file)
    assert data["generations"] == 2 and data["best_fitness"].tolist() == [0.0, 1.0]
    runlog.mark_complete(run_file)
    attrs = runlog.read_run(run_file)["attrs"]
    assert attrs["status"] == "complete" and attrs["end_time"]


def test_readers_name_a_file_that_is_no_run_log(tmp_path, run_file):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(ValueError, match="not a readable HDF5 run log"):
        runlog.read_run(junk)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["kind"] = "something"
    with pytest.raises(ValueError, match="expected a run log of kind 'evolution_run'"):
        runlog.open_run(other)
    with h5py.File(run_file, "a") as f:
        del f["controller"]
    with pytest.raises(ValueError, match="lacks its evolution/checkpoint/controller"):
        runlog.read_run(run_file)


def test_a_fifo_or_a_device_is_named_never_opened(tmp_path, run_file):
    """h5py's open of a FIFO blocks until something writes into it (summary, report, the
    re-tests and resume hung, and an interrupt's "what is saved" with them): every reader asks
    first what stands there."""
    from helpers import fifo

    runlog.append_generation(run_file, row(0), {}, 0)
    assert runlog.held_generations(run_file) == 1
    pipe = tmp_path / "arena10" / "run1.h5"
    with fifo(pipe) as state:
        with pytest.raises(ValueError, match=f"^{pipe}: not a regular file \\(a FIFO\\)$"):
            runlog.read_run(pipe)
        assert runlog.held_generations(pipe) == 0  # the interrupt's count: no wait either
    assert not state["blocked"]
    with pytest.raises(ValueError, match="^/dev/zero: not a regular file \\(a character "
                       "device\\)$"):  # fmt: skip
        runlog.open_run("/dev/zero")
    assert runlog.held_generations(tmp_path / "none.h5") == 0


def test_plain_value():
    assert runlog.plain_value(b"x") == "x" and runlog.plain_value(np.int64(3)) == 3
    assert isinstance(runlog.plain_value(np.float32(1.5)), float)


def filled(run_file, n: int = 3):
    for g in range(n):
        runlog.append_generation(run_file, row(g), {"state": g}, g)
    return run_file


def shorten(path, name: str) -> None:
    """Drop the last generation of one dataset, in place (as a bad copy or tool would)."""
    with h5py.File(path, "a") as f:
        ds = f[f"evolution/{name}"]
        ds.resize(ds.shape[0] - 1, axis=0)


@pytest.mark.parametrize("name", ["candidates", "population", "rng_state", "row_sha256"])
def test_every_dataset_must_hold_every_generation(run_file, name):
    shorten(filled(run_file), name)
    with pytest.raises(ValueError) as exc:
        runlog.read_run(run_file)
    assert str(exc.value) == (f"{run_file}: damaged run log: evolution/{name} holds 2 "
                              "generations, the file 3")  # fmt: skip


def test_a_changed_value_fails_its_row_checksum(run_file):
    filled(run_file)
    with h5py.File(run_file, "a") as f:
        f["evolution/candidate_fitness"][1, 0, 0] += 1e-12
    with pytest.raises(ValueError, match=r"damaged run log: generation 1 does not match its "
                       r"checksum \(evolution/row_sha256\)"):  # fmt: skip
        runlog.read_run(run_file)


def test_the_recorded_counts_must_agree(run_file):
    filled(run_file)
    with h5py.File(run_file, "a") as f:
        f.attrs["generations_complete"] = 4
    with pytest.raises(ValueError, match="generations_complete = 4 but evolution/generation "
                       "holds 3"):  # fmt: skip
        runlog.read_run(run_file)


def test_a_file_from_before_checksums_gets_them(run_file):
    filled(run_file, 2)
    with h5py.File(run_file, "a") as f:
        del f["evolution/row_sha256"]
    assert runlog.read_run(run_file)["generations"] == 2  # lengths checked, no checksums yet
    runlog.append_generation(run_file, row(2), {"state": 2}, 2)
    with h5py.File(run_file, "r") as f:
        sums = [s.decode() for s in f["evolution/row_sha256"][()]]
    assert sums == [runlog.row_checksum(row(g), f'{{"state": {g}}}') for g in range(3)]


def test_one_provenance_record_per_segment(run_file):
    two = {"backend_cpu_threads": 2}
    runlog.create(run_file, attrs={"run": 0, **two}, reservoir=np.eye(9), population=P, genes=G,
                  repetitions=R, segment=two)  # fmt: skip
    filled(run_file, 3)
    runlog.begin_segment(run_file, 3, {"backend_cpu_threads": 1})  # a resume, one thread
    runlog.begin_segment(run_file, 3, {"backend_cpu_threads": 4})  # it saved nothing: replaced
    runlog.append_generation(run_file, row(3), {"state": 3}, 3)
    segments = runlog.read_run(run_file)["provenance"]
    assert [(s["first_generation"], s["backend_cpu_threads"]) for s in segments] == [(0, 2), (3, 4)]
    assert all(s["start_time"] for s in segments)
    runlog.truncate(run_file, 2)  # resume brought it back to generation 2
    runlog.begin_segment(run_file, 2, {"backend_cpu_threads": 1})
    segments = runlog.read_run(run_file)["provenance"]
    assert [(s["first_generation"], s["backend_cpu_threads"]) for s in segments] == [(0, 2), (2, 1)]


def test_reseal_takes_a_change_made_on_purpose(run_file):
    filled(run_file)
    with h5py.File(run_file, "a") as f:
        f["evolution/best_fitness"][-1] = 0.99
    with pytest.raises(ValueError, match="generation 2 does not match its checksum"):
        runlog.read_run(run_file)
    runlog.reseal(run_file)
    data = runlog.read_run(run_file)
    assert data["best_fitness"][-1] == 0.99
    with h5py.File(run_file, "r") as f:
        assert f["checkpoint/best_fitness"][()] == 0.99


def test_every_logged_variable_labels_itself(run_file):
    """CF-style long_name and units on every dataset of the file (the evolution group, its
    dimension scales, the reservoir, the checkpoint, the provenance), read by xarray (so
    `best_fitness.plot()` labels its axis), old files labelled at their next commit."""
    import xarray as xr
    from helpers import assert_labelled, strip_labels

    filled(run_file, 2)
    runlog.begin_segment(run_file, 2, {"backend_cpu_threads": 1})
    names = assert_labelled(run_file)
    assert {"evolution/candidate", "controller/reservoir", "checkpoint/fitness", "provenance",
            "segment", "controller/hidden"} <= names  # fmt: skip
    evo = xr.open_dataset(run_file, engine="h5netcdf", group="evolution")
    for name in evo.variables:
        assert evo[name].attrs.get("long_name"), name
    assert evo.best_fitness.attrs["long_name"] == "best fitness so far"
    assert evo.best_fitness.attrs["units"] == "1"
    assert evo.evaluation_seconds.attrs["units"] == "s"
    assert "units" not in evo.rng_state.attrs  # text
    evo.close()
    strip_labels(run_file)  # a file from before the labels
    runlog.append_generation(run_file, row(2), {"g": 2}, 2)
    assert assert_labelled(run_file) == names
    with h5py.File(run_file) as f:
        assert f["evolution/best_fitness"].attrs["long_name"] == "best fitness so far"
    runlog.read_run(run_file)  # verified on reading: labels are not part of a row's checksum
    runlog.truncate(run_file, 1)  # a new checkpoint: labelled too
    assert assert_labelled(run_file) == names


def test_an_optimiser_run_file_labels_itself(tmp_path):
    """The rows of CMA-ES and MAP-Elites (fitness, descriptors, the archive) too."""
    from helpers import assert_labelled

    from taichi_swarm.study.optimisers.map_elites import MAPElites, MAPElitesConfig

    opt = MAPElites(MAPElitesConfig(population=10, generations=2, cells=(2, 2, 2)), 1, G)
    path = tmp_path / "run0.h5"
    runlog.create(path, attrs={"run": 0}, reservoir=np.eye(9), population=10, genes=G,
                  repetitions=R, layout=runlog.optimiser_layout(opt.row_datasets()),
                  sizes=opt.row_sizes())  # fmt: skip
    names = assert_labelled(path)
    assert {"evolution/descriptors", "evolution/archive_objective", "evolution/cell",
            "evolution/measure", "evolution/fitness"} <= names  # fmt: skip
