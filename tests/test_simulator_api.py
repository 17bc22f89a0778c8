"""The Python interface of SPEC.md section 10: input validation, landscapes and maps, evaluate,
state round trips, chunked runs and fresh accumulators."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import taichi_swarm as ts
from taichi_swarm.landscapes import field_grid

S = 3
N = 5


# --------------------------------------------------------------------------------------------
# SimConfig validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("arena_size", -10.0),
        ("arena_size", 0.0),
        ("arena_size", math.nan),
        ("arena_size", math.inf),
        ("arena_size", "10"),
        ("cell_size", -0.04),
        ("robot_radius", -0.055),
        ("robot_radius", 6.0),  # 2r >= L
        ("dt", 0.0),
        ("duration", -600.0),
        ("duration", 0.01),  # less than one control period
        ("control_period", 0.07),  # not a multiple of dt
        ("sensor_range", -2.0),
        ("spawn_spacing", -0.4),
        ("spawn_box", 0.0),
        ("max_wheel_speed", -1.0),
        ("n_robots", 0),
        ("n_robots", -14),
        ("n_robots", 2.5),
        ("n_robots", True),
        ("collision_iterations", -1),
        ("spawn_max_draws", 0),
        ("landscape", "hill"),
        ("controller", "lstm"),
        ("walls", "yes"),
        ("reservoir_scale", -1.0),
        ("map_file", "field.npy"),  # a map file without landscape = "map"
    ],
)
def test_simconfig_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field) as exc:
        ts.SimConfig(**{field: value})
    assert "expected" in str(exc.value)  # says what is accepted


def test_simconfig_map_needs_a_file():
    with pytest.raises(ValueError, match="map_file"):
        ts.SimConfig(landscape="map")
    with pytest.raises(ValueError, match="map_file.*npy"):
        ts.SimConfig(landscape="map", map_file="field.txt")


def test_unknown_config_key_is_named():
    with pytest.raises(ValueError, match="arena_sise"):
        ts.SimConfig.from_dict({"arena_sise": 10.0})


# --------------------------------------------------------------------------------------------
# Map files: rejected before any kernel runs
# --------------------------------------------------------------------------------------------


def _bad_maps(tmp_path):
    maps = {}
    maps["missing"] = tmp_path / "missing.npy"
    maps["three_d"] = tmp_path / "cube.npy"
    np.save(maps["three_d"], np.zeros((4, 4, 3)))
    maps["text_as_npy"] = tmp_path / "notes.npy"
    maps["text_as_npy"].write_text("this is not an array\n")
    maps["text_as_png"] = tmp_path / "notes.png"
    maps["text_as_png"].write_text("this is not an image\n")
    maps["rgb_png"] = tmp_path / "colour.png"
    Image.new("RGB", (8, 8), (10, 200, 30)).save(maps["rgb_png"])
    maps["above_255"] = tmp_path / "hot.npy"
    np.save(maps["above_255"], np.full((4, 4), 300.0))
    maps["negative"] = tmp_path / "cold.npy"
    np.save(maps["negative"], np.full((4, 4), -1.0))
    maps["nan"] = tmp_path / "nan.npy"
    np.save(maps["nan"], np.array([[1.0, np.nan], [2.0, 3.0]]))
    maps["png_16bit"] = tmp_path / "deep.png"
    Image.fromarray(np.full((8, 8), 1000, dtype=np.uint16)).save(maps["png_16bit"])
    maps["strings"] = tmp_path / "strings.npy"
    np.save(maps["strings"], np.array([["a", "b"], ["c", "d"]]))
    return maps


BAD_MAPS = ["missing", "three_d", "text_as_npy", "text_as_png", "rgb_png", "above_255",
            "negative", "nan", "png_16bit", "strings"]  # fmt: skip


@pytest.mark.parametrize("kind", BAD_MAPS)
def test_bad_map_file_is_rejected(tmp_path, kind):
    """Either SimConfig or, at the latest, the Simulator (which builds the field) rejects it."""
    path = _bad_maps(tmp_path)[kind]
    with pytest.raises(ValueError, match="map_file"):
        cfg = ts.SimConfig(landscape="map", map_file=str(path))
        ts.Simulator(cfg, 1)


# --------------------------------------------------------------------------------------------
# Simulator inputs: rejected with the field named, state unchanged
# --------------------------------------------------------------------------------------------


GOOD_G = np.random.default_rng(0).uniform(-2, 2, (S, 18))  # what the fixture sets
GOOD_W = np.zeros((9, 9))
NAN_G = np.where(np.arange(18) == 4, np.nan, 0.0) * np.ones((S, 1))
# The reservoir cases pass the genomes the simulator already holds, so they test the message and
# the reservoir; test_rejected_reservoir_keeps_old_genomes covers new genomes with a bad reservoir.


@pytest.fixture
def sim():
    cfg = ts.SimConfig(n_robots=N, duration=1.0)
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    sim.set_controllers(GOOD_G, np.random.default_rng(1).uniform(-1, 1, (9, 9)))
    return sim


def snapshot(sim):
    pos, head = sim.get_state()
    return pos.copy(), head.copy(), sim.actions().copy()


def assert_unchanged(sim, before):
    for a, b in zip(before, snapshot(sim), strict=True):
        np.testing.assert_array_equal(a, b)


BAD_CALLS = {
    "genomes_short": ("genomes", lambda s: s.set_controllers(np.zeros((S, 17)), GOOD_W)),
    "genomes_batch": ("genomes", lambda s: s.set_controllers(np.zeros((S + 1, 18)), GOOD_W)),
    "genomes_1d": ("genomes", lambda s: s.set_controllers(np.zeros(18), GOOD_W)),
    "genomes_nan": ("genomes", lambda s: s.set_controllers(NAN_G, GOOD_W)),
    "genomes_inf": ("genomes", lambda s: s.set_controllers(np.full((S, 18), np.inf), GOOD_W)),
    "genomes_text": ("genomes", lambda s: s.set_controllers([["x"] * 18] * S, GOOD_W)),
    "reservoir_shape": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((9, 8)))),
    "reservoir_batch": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((S + 1, 9, 9)))),
    "reservoir_paper_shape": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.zeros((2, 9, 9)))),
    "reservoir_nan": ("w_hidden", lambda s: s.set_controllers(GOOD_G, np.full((9, 9), np.nan))),
    "reservoir_none": ("w_hidden", lambda s: s.set_controllers(GOOD_G, None)),
    "seeds_length": ("seeds", lambda s: s.reset(np.arange(S + 1))),
    "seeds_2d": ("seeds", lambda s: s.reset(np.arange(S)[:, None])),
    "seeds_negative": ("seeds", lambda s: s.reset(np.array([1, -2, 3]))),
    "seeds_float": ("seeds", lambda s: s.reset(np.array([1.0, 2.0, 3.0]))),
    "seeds_empty": ("seeds", lambda s: s.reset(np.array([], dtype=np.int64))),
    "positions_shape": ("positions", lambda s: s.set_state(np.zeros((S, N, 3)), np.zeros((S, N)))),
    "positions_robots": (
        "positions", lambda s: s.set_state(np.zeros((S, N + 1, 2)), np.zeros((S, N)))
    ),
    "positions_nan": (
        "positions", lambda s: s.set_state(np.full((S, N, 2), np.nan), np.zeros((S, N)))
    ),
    "headings_shape": ("headings", lambda s: s.set_state(np.ones((S, N, 2)), np.zeros((S, N, 1)))),
    "headings_inf": (
        "headings", lambda s: s.set_state(np.ones((S, N, 2)), np.full((S, N), np.inf))
    ),
    "steps_zero": ("steps", lambda s: s.run(steps=0)),
    "steps_negative": ("steps", lambda s: s.run(steps=-5, traces=True)),
    "steps_float": ("steps", lambda s: s.run(steps=2.5)),
    "steps_bool": ("steps", lambda s: s.run(steps=True)),
    "record_every_zero": ("record_every", lambda s: s.run(steps=5, record=True, record_every=0)),
    "chunks_steps_zero": ("steps", lambda s: next(s.run_chunks(steps=0))),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(BAD_CALLS))
def test_bad_input_is_named_and_changes_nothing(sim, case):
    field, call = BAD_CALLS[case]
    before = snapshot(sim)
    with pytest.raises(ValueError, match=field) as exc:
        call(sim)
    assert "expected" in str(exc.value)
    assert_unchanged(sim, before)


def test_rejected_reservoir_keeps_old_genomes(sim):
    before = snapshot(sim)
    new = np.full((S, 18), 3.0)
    with pytest.raises(ValueError, match="w_hidden"):
        sim.set_controllers(new, np.zeros((9, 8)))
    assert_unchanged(sim, before)


def test_paper_controller_reservoir_shapes():
    cfg = ts.SimConfig(n_robots=N, controller="paper")
    sim = ts.Simulator(cfg, S)
    sim.reset(np.arange(S))
    with pytest.raises(ValueError, match=r"w_hidden.*\(2, 9, 9\)"):
        sim.set_controllers(GOOD_G, np.zeros((9, 9)))
    sim.set_controllers(GOOD_G, np.zeros((2, 9, 9)))
    sim.set_controllers(GOOD_G, np.zeros((S, 2, 9, 9)))
    assert sim.actions().shape == (S, N, 2)


def test_simulator_arguments():
    cfg = ts.SimConfig(n_robots=N)
    for bad in (0, -1, 2.0, True):
        with pytest.raises(ValueError, match="n_swarms"):
            ts.Simulator(cfg, bad)
    with pytest.raises(ValueError, match="cfg"):
        ts.Simulator({"arena_size": 10.0}, 2)


def test_evaluate_rejects_bad_input():
    cfg = ts.SimConfig(n_robots=N, duration=1.0)
    g, w, sd = np.zeros((2, 18)), np.zeros((9, 9)), np.arange(4).reshape(2, 2)
    with pytest.raises(ValueError, match="reduce.*min"):
        ts.evaluate(cfg, g, w, sd, reduce="mean")
    with pytest.raises(ValueError, match="seeds"):
        ts.evaluate(cfg, g, w, np.arange(6).reshape(3, 2))  # P mismatch
    with pytest.raises(ValueError, match="seeds"):
        ts.evaluate(cfg, g, w, np.arange(2))  # not (P, R)
    with pytest.raises(ValueError, match="genomes"):
        ts.evaluate(cfg, np.zeros((2, 9)), w, sd)
    with pytest.raises(ValueError, match="w_hidden"):
        ts.evaluate(cfg, g, np.zeros((3, 9, 9)), sd)
    with pytest.raises(ValueError, match="cfg"):
        ts.evaluate(None, g, w, sd)


# --------------------------------------------------------------------------------------------
# Landscapes
# --------------------------------------------------------------------------------------------


def cell_centre(k):
    return (k + 0.5) * 0.04


def cone(x, y, cx, cy, radius, peak):
    return peak * max(0.0, 1.0 - math.hypot(x - cx, y - cy) / radius)


CELLS = [(0, 0), (124, 124), (125, 125), (249, 0), (37, 200), (75, 125), (175, 125), (249, 249)]


@pytest.mark.parametrize("landscape", ["circle", "linear", "bimodal"])
@pytest.mark.parametrize("L", [10.0, 30.0])
def test_landscape_formulas(landscape, L):
    """SPEC section 1: cell (i, j) holds the formula at its centre; grid[j, i] (row = y)."""
    cfg = ts.SimConfig(arena_size=L, landscape=landscape)
    grid = field_grid(cfg)
    n = int(math.ceil(L / 0.04 - 1e-9))
    assert grid.shape == (n, n) and grid.dtype == np.float32
    scale = L / 10.0
    for i0, j0 in CELLS:
        i, j = int(i0 * scale), int(j0 * scale)
        x, y = cell_centre(i), cell_centre(j)
        if landscape == "circle":
            want = cone(x, y, L / 2, L / 2, L / 2, 255.0)
        elif landscape == "linear":
            want = 255.0 * x / L
        else:
            want = max(cone(x, y, 0.3 * L, 0.5 * L, L / 2, 255.0),
                       cone(x, y, 0.7 * L, 0.5 * L, L / 2, 153.0))  # fmt: skip
        assert grid[j, i] == pytest.approx(want, abs=1e-4), (i, j)
    assert 0.0 <= grid.min() and grid.max() <= 255.0
    if landscape == "linear":  # rises along +x, constant along y
        assert np.all(np.diff(grid, axis=1) > 0) and np.all(np.diff(grid, axis=0) == 0)
    if landscape == "bimodal":
        row = grid[int(n / 2)]
        assert row.argmax() < n / 2  # the 255 peak on the left
        assert row[int(0.7 * n)] == pytest.approx(153 * (1 - 0.02 / (L / 2)), abs=1)


@pytest.mark.parametrize("landscape", ["linear", "bimodal"])
def test_simulator_reads_landscape(landscape):
    cfg = ts.SimConfig(n_robots=4, landscape=landscape)
    pts = np.array([[1.01, 5.01], [3.01, 5.01], [7.01, 5.01], [9.01, 2.01]])
    sim = ts.Simulator(cfg, 1)
    sim.set_state(pts[None], np.zeros((1, 4)))
    g = (sim.observe()[0, :, 8].astype(np.float64) + 1) * 127.5
    grid = field_grid(cfg)
    want = [grid[int(y / 0.04), int(x / 0.04)] for x, y in pts]
    np.testing.assert_allclose(g, want, atol=2e-4)


MAP = np.array(
    [
        [0, 10, 20, 30],  # row 0: y in [0, 2.5) for a 10 m arena
        [40, 50, 60, 70],
        [80, 90, 100, 110],
        [120, 130, 140, 150],  # row 3: y in [7.5, 10)
    ],
    dtype=np.float64,
)[:, :3]  # 4 rows (y) x 3 columns (x): not square, so a transpose would show
POINTS = [(0.5, 0.5), (4.0, 0.5), (9.5, 0.5), (0.5, 9.5), (5.0, 6.0), (9.5, 9.5), (2.0, 3.0)]


def expected_map_value(x, y, rows_y_up, L=10.0):
    """Nearest neighbour: the map pixel holding the centre of the robot's 0.04 m cell."""
    cx, cy = cell_centre(math.floor(x / 0.04)), cell_centre(math.floor(y / 0.04))
    r = min(int(cy / L * rows_y_up.shape[0]), rows_y_up.shape[0] - 1)
    c = min(int(cx / L * rows_y_up.shape[1]), rows_y_up.shape[1] - 1)
    return rows_y_up[r, c]


def read_back(path):
    cfg = ts.SimConfig(n_robots=len(POINTS), landscape="map", map_file=str(path))
    sim = ts.Simulator(cfg, 1)
    sim.set_state(np.array([POINTS]), np.zeros((1, len(POINTS))))
    g = (sim.observe()[0, :, 8].astype(np.float64) + 1) * 127.5
    sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
    return g, sim


def test_npy_map_row_index_is_y(tmp_path):
    path = tmp_path / "field.npy"
    np.save(path, MAP)
    g, sim = read_back(path)
    want = [expected_map_value(x, y, MAP) for x, y in POINTS]
    np.testing.assert_allclose(g, want, atol=2e-4)
    assert want[3] == 120.0 and want[2] == 20.0  # (0.5, 9.5): last row; (9.5, 0.5): last column
    out = sim.run(steps=1, traces=True)
    np.testing.assert_allclose(out.mean_field[0, 0], np.mean(want) / 255, atol=1e-6)


def test_png_map_row_zero_is_top(tmp_path):
    path = tmp_path / "field.png"
    Image.fromarray(MAP.astype(np.uint8), mode="L").save(path)  # image row 0 = top edge (y = L)
    g, _ = read_back(path)
    want = [expected_map_value(x, y, MAP[::-1]) for x, y in POINTS]
    np.testing.assert_allclose(g, want, atol=2e-4)
    assert want[3] == 0.0 and want[0] == 120.0  # top-left pixel at the top-left of the arena


# --------------------------------------------------------------------------------------------
# evaluate, state round trips, chunked runs, fresh accumulators
# --------------------------------------------------------------------------------------------


def test_evaluate_reduce_none_and_min():
    cfg = ts.SimConfig(n_robots=N, duration=5.0)
    rng = np.random.default_rng(2)
    P, R = 4, 3
    g = rng.uniform(-2, 2, (P, 18))
    sd = np.arange(P * R).reshape(P, R) + 100
    w = rng.uniform(-1, 1, (9, 9))
    per_rep = ts.evaluate(cfg, g, w, sd, reduce=None)
    assert per_rep.shape == (P, R)
    assert np.all((per_rep >= 0) & (per_rep <= 1)) and np.ptp(per_rep) > 0
    best = ts.evaluate(cfg, g, w, sd)
    np.testing.assert_array_equal(best, per_rep.min(axis=1))
    # per-candidate reservoirs and steps
    short = ts.evaluate(cfg, g, np.zeros((P, 9, 9)), sd, reduce=None, steps=7)
    assert short.shape == (P, R)


def test_get_state_round_trip_wraps_headings():
    cfg = ts.SimConfig(n_robots=N)
    sim = ts.Simulator(cfg, 2)
    rng = np.random.default_rng(8)
    pos = rng.uniform(-3.0, 13.0, (2, N, 2))
    head = np.array([[0.5, 4.0, -4.0, 7 * np.pi + 0.2, -np.pi], [100.0, -2.0, 3.0, -7.5, 0.0]])
    sim.set_state(pos, head)
    p, h = sim.get_state()
    assert p.shape == (2, N, 2) and h.shape == (2, N)
    np.testing.assert_array_equal(p, pos.astype(np.float32))
    wrapped = (head + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(h, wrapped, rtol=0, atol=1e-6)
    assert np.all(h >= np.float32(-np.pi)) and np.all(h < np.float32(np.pi))
    np.testing.assert_allclose(np.cos(h), np.cos(head), atol=1e-6)
    np.testing.assert_allclose(np.sin(h), np.sin(head), atol=1e-6)
    # a second round trip gives the same positions and the same angles (an input of -pi is kept
    # as float32(-pi) = -3.1415927 < -pi, which the float64 wrap then sends to +3.1415925)
    sim.set_state(p, h)
    p2, h2 = sim.get_state()
    np.testing.assert_array_equal(p2, p)
    dh = (h2.astype(np.float64) - h + np.pi) % (2 * np.pi) - np.pi
    assert np.abs(dh).max() <= 2.5e-7


def test_heading_just_below_pi_stays_in_range():
    sim = ts.Simulator(ts.SimConfig(n_robots=1), 1)
    sim.set_state(np.array([[[5.0, 5.0]]]), np.array([[np.pi - 1e-9]]))
    _, h = sim.get_state()
    assert h[0, 0] < np.float32(np.pi)


def chunk_sim(steps_cfg=2.0):
    cfg = ts.SimConfig(n_robots=N, duration=steps_cfg)
    sim = ts.Simulator(cfg, 2)
    sim.reset([11, 12])
    rng = np.random.default_rng(4)
    sim.set_controllers(rng.uniform(-2, 2, (2, 18)), rng.uniform(-1, 1, (9, 9)))
    return sim


@pytest.mark.parametrize("record_every", [1, 3])
def test_run_chunks_concatenate_to_run(record_every):
    T = 1100  # more than two chunks of 500 periods (498 with record_every = 3)
    sim = chunk_sim()
    start = sim.get_state()
    out = sim.run(steps=T, record=True, record_every=record_every)
    end = sim.get_state()
    sim.set_state(*start)
    chunks = list(sim.run_chunks(steps=T, record=True, record_every=record_every))
    assert len(chunks) >= 3
    assert [c.t0 for c in chunks] == list(np.cumsum([0] + [c.n for c in chunks[:-1]]))
    assert sum(c.n for c in chunks) == T
    for name in ("mean_field", "order", "collisions", "positions", "headings"):
        cat = np.concatenate([getattr(c, name) for c in chunks], axis=1)
        np.testing.assert_array_equal(cat, getattr(out, name), err_msg=name)
    assert out.positions.shape[1] == math.ceil(T / record_every)
    total = sum(c.fitness_sum for c in chunks)
    np.testing.assert_allclose(total / T, out.fitness, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.fitness, out.mean_field.mean(axis=1), rtol=0, atol=1e-6)
    for a, b in zip(end, sim.get_state(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_run_twice_from_same_state_identical_and_fresh_accumulators():
    sim = chunk_sim()
    start = sim.get_state()
    a = sim.run(steps=50)
    sim.set_state(*start)
    b = sim.run(steps=50, traces=True)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    c = sim.run(steps=50, traces=True)  # continues from the end of b, fresh sums
    np.testing.assert_allclose(c.fitness, c.mean_field.mean(axis=1), rtol=0, atol=1e-6)
    # an accumulator carried over from b would give the mean over all 100 periods instead
    carried = (b.mean_field.sum(axis=1) + c.mean_field.sum(axis=1)) / 100
    assert np.abs(c.fitness - carried).max() > 1e-4


def test_run_defaults_to_duration_and_optional_outputs():
    sim = chunk_sim(steps_cfg=2.0)  # T = 20
    out = sim.run()
    assert out.fitness.shape == (2,) and out.mean_field is None and out.positions is None
    out = sim.run(traces=True)
    assert out.mean_field.shape == out.order.shape == out.collisions.shape == (2, 20)
    assert out.positions is None
    out = sim.run(record=True, record_every=6)
    assert out.positions.shape == (2, 4, N, 2) and out.headings.shape == (2, 4, N)
    assert out.collisions.dtype.kind == "i"
