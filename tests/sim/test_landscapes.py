"""landscapes: the fields of docs/model.md §1 against their formulas, sampling, user maps (and
their rejection before any kernel runs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

import taichi_swarm as ts
from taichi_swarm.config import SimConfig
from taichi_swarm.sim import landscapes
from taichi_swarm.sim.landscapes import field_grid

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
    """docs/model.md §1: cell (i, j) holds the formula at its centre; grid[j, i] (row = y)."""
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


# The follow-ups' maps (docs/followups.md), at cell centres (the the study's floor reading)


@pytest.mark.parametrize("L", [10.0, 30.0])
def test_followup_cones_and_ramps(L):
    n = int(math.ceil(L / 0.04 - 1e-9))
    cells = [(0, 0), (n - 1, 0), (0, n - 1), (n // 2, n // 3), (n - 1, n - 1), (17, n // 2 - 1)]
    formulas = {
        "circle_corner": lambda x, y: 255.0 * max(0.0, 1.0 - math.hypot(x, y) / L),
        "linear_falling": lambda x, y: 255.0 * (1.0 - x / L),
        "linear_sym": lambda x, y: 255.0 * (1.0 - abs(x - L / 2) / (L / 2)),
    }
    grids = {}
    for name, formula in formulas.items():
        grid = grids[name] = field_grid(ts.SimConfig(arena_size=L, landscape=name))
        assert grid.shape == (n, n) and grid.dtype == np.float32
        for i, j in cells:
            want = formula(cell_centre(i), cell_centre(j))
            assert grid[j, i] == pytest.approx(want, abs=1e-4), (name, i, j)
        assert 0.0 <= grid.min() and grid.max() <= 255.0
    corner = grids["circle_corner"]
    assert corner[0, 0] == corner.max() > 254 and corner[-1, -1] == 0.0  # zero beyond L
    assert 0.0 < corner[0, -1] < 0.6  # (L - 0.02, 0.02): just inside L
    falling = grids["linear_falling"]  # the authors' linear falls along +x, flat along y
    assert np.all(np.diff(falling, axis=1) < 0) and np.all(np.diff(falling, axis=0) == 0)
    assert falling[0, 0] > 254 and falling[0, -1] < 1
    tent = grids["linear_sym"]
    np.testing.assert_allclose(tent, tent[:, ::-1], atol=1e-4)
    assert tent[0, n // 2 - 1] == pytest.approx(255 * (1 - 0.02 / (L / 2)), abs=1e-3)
    assert tent[0, 0] < 2 and np.all(np.diff(tent[0, : n // 2]) > 0)


@pytest.mark.parametrize("L", [10.0, 30.0])
def test_bimodal_equal_two_equal_exponential_peaks(L):
    """S = e^(-d1/l) + e^(-d2/l), l = 7.5 m x L / 30, peaks at (L/2, L/4), (L/2, 3L/4),
    min-max normalised over the grid: 0 at the corner cells, 255 at the peak cells."""
    cfg = ts.SimConfig(arena_size=L, landscape="bimodal_equal")
    grid = field_grid(cfg).astype(np.float64)
    n = grid.shape[0]
    decay = 7.5 * L / 30

    def S(x, y):
        return sum(math.exp(-math.hypot(x - L / 2, y - fy * L) / decay) for fy in (0.25, 0.75))

    lo = S(cell_centre(0), cell_centre(0))  # the corners are furthest from both peaks
    k = round(L / 2 / 0.04 - 0.5)  # the cell centres nearest x = L/2 and y = L/4
    hi = max(S(cell_centre(i), cell_centre(j)) for i in (k - 1, k) for j in
             (round(L / 4 / 0.04 - 0.5) - 1, round(L / 4 / 0.04 - 0.5)))  # fmt: skip
    assert grid.min() == 0.0 and grid.max() == pytest.approx(255.0, abs=1e-4)
    rng = np.random.default_rng(0)
    for i, j in rng.integers(0, n, size=(25, 2)):
        want = 255 * (S(cell_centre(i), cell_centre(j)) - lo) / (hi - lo)
        assert grid[j, i] == pytest.approx(want, abs=2e-4), (i, j)
    # two equal peaks: mirror-symmetric in y (and in x) about the centre
    np.testing.assert_allclose(grid, grid[::-1], atol=2e-4)
    np.testing.assert_allclose(grid, grid[:, ::-1], atol=2e-4)
    j1, j2 = int(0.25 * L / 0.04), int(0.75 * L / 0.04)
    assert grid[j1, n // 2] > 250 and grid[j2, n // 2] > 250 and grid[n // 2, n // 2] < 200


@pytest.mark.parametrize("landscape", ["linear", "bimodal", "circle_corner", "bimodal_equal",
                                       "linear_falling", "linear_sym"])  # fmt: skip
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


def test_sample_reads_the_cell_of_the_centre_and_zero_outside():
    cfg = SimConfig(arena_size=10.0)
    g = landscapes.field_grid(cfg)
    pts = np.array([[5.0, 5.0], [0.05, 0.09], [-0.01, 5.0], [10.0, 5.0], [5.0, 10.5]])
    got = landscapes.sample(cfg, g, pts)
    assert got[0] == g[125, 125] and got[1] == g[2, 1]
    assert list(got[2:]) == [0.0, 0.0, 0.0]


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
