"""landscapes: the fields of docs/model.md §1 against their formulas, sampling, user maps (and
their rejection before any kernel runs)."""

from __future__ import annotations

import json
import math
from fractions import Fraction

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


# --------------------------------------------------------------------------------------------
# User maps: .npy and .png read alike, a picture of the arena seen from above (y up), resampled
# by nearest cell (docs/model.md §1)
# --------------------------------------------------------------------------------------------

MAP = np.array(
    [
        [10, 20, 30],  # file row 0: the top, y in [7.5, 10) of a 10 m arena (map_origin "upper")
        [40, 50, 60],
        [70, 80, 90],
        [100, 110, 120],  # file row 3: the bottom, y in [0, 2.5)
    ],
    dtype=np.uint8,
)  # 4 rows x 3 columns: not square, so a transpose would show; no value twice, nor 0
POINTS = [(0.5, 0.5), (4.0, 0.5), (9.5, 0.5), (0.5, 9.5), (5.0, 6.0), (9.5, 9.5), (2.0, 3.0)]


def save(arr, path):
    """The same array as a .npy or as a grayscale .png, by the path's suffix."""
    if path.suffix == ".npy":
        np.save(path, arr)
    else:
        Image.fromarray(np.asarray(arr, dtype=np.uint8), mode="L").save(path)
    return path


def map_cfg(path, **changes):
    return ts.SimConfig(landscape="map", map_file=str(path), **changes)


def map_cell(k, n, L=10.0):
    """The map cell of n along an axis (over [0, L)) that holds grid cell k's centre, exactly:
    floor((k + 1/2) 0.04 n / L), the one above on a boundary (half-open cells)."""
    return min(math.floor(Fraction(2 * k + 1, 50) * n / Fraction(L)), n - 1)


def expected_map_value(x, y, rows_y_up, L=10.0):
    """Nearest cell: the map cell (row 0 at y = 0 here) that holds the centre of the robot's
    0.04 m grid cell."""
    i, j = math.floor(x / 0.04), math.floor(y / 0.04)
    return rows_y_up[map_cell(j, rows_y_up.shape[0], L), map_cell(i, rows_y_up.shape[1], L)]


def read_back(cfg):
    """What the robots at POINTS sense of cfg's field (the simulator, not field_grid), and the
    mean field over one period of the run."""
    sim = ts.Simulator(cfg.replace(n_robots=len(POINTS)), 1)
    sim.set_state(np.array([POINTS]), np.zeros((1, len(POINTS))))
    g = (sim.observe()[0, :, 8].astype(np.float64) + 1) * 127.5
    sim.set_controllers(np.zeros((1, 18)), np.zeros((9, 9)))
    out = sim.run(steps=1, traces=True)
    return g, out.mean_field[0, 0]


@pytest.mark.parametrize("origin", ["upper", "lower"])
def test_npy_and_png_of_one_array_give_one_field(tmp_path, origin):
    """One array saved as .npy (uint8 and float64) and as .png: the same field grid, for
    either map_origin."""
    arr = np.random.default_rng(3).integers(0, 256, (37, 23), dtype=np.uint8)  # non-square
    paths = [save(arr, tmp_path / "m.npy"), save(arr.astype(np.float64), tmp_path / "f.npy"),
             save(arr, tmp_path / "m.png")]  # fmt: skip
    grids = [field_grid(map_cfg(p, map_origin=origin)) for p in paths]
    assert np.array_equal(grids[0], grids[2]) and np.array_equal(grids[1], grids[2])
    assert len(np.unique(grids[2])) > 100  # the map, not a constant
    flipped = field_grid(map_cfg(paths[2], map_origin="lower" if origin == "upper" else "upper"))
    assert not np.array_equal(flipped, grids[2])  # the origin matters


@pytest.mark.parametrize("suffix", [".npy", ".png"])
def test_default_origin_puts_row_zero_at_the_top(tmp_path, suffix):
    """map_origin = "upper" (the default): the array as imshow(arr) shows it, the top-left
    element at the top-left of the arena (x = 0, y = L), the last row at y = 0."""
    cfg = map_cfg(save(MAP, tmp_path / f"field{suffix}"))
    assert cfg.map_origin == "upper"
    grid, L = field_grid(cfg), cfg.arena_size
    corners = [(0.01, L - 0.01), (L - 0.01, L - 0.01), (0.01, 0.01), (L - 0.01, 0.01)]
    got = landscapes.sample(cfg, grid, np.array(corners))
    assert list(got) == [MAP[0, 0], MAP[0, -1], MAP[-1, 0], MAP[-1, -1]] == [10, 30, 100, 120]
    g, mean = read_back(cfg)
    want = [expected_map_value(x, y, MAP[::-1]) for x, y in POINTS]
    np.testing.assert_allclose(g, want, atol=2e-4)
    assert want[3] == 10 and want[0] == 100  # (0.5, 9.5): file row 0; (0.5, 0.5): the last
    np.testing.assert_allclose(mean, np.mean(want) / 255, atol=1e-6)


@pytest.mark.parametrize("suffix", [".npy", ".png"])
def test_lower_origin_puts_row_zero_at_y_zero(tmp_path, suffix):
    """map_origin = "lower" (row = y cell, the authors' arrays): file row 0 at y = 0."""
    cfg = map_cfg(save(MAP, tmp_path / f"field{suffix}"), map_origin="lower")
    grid, L = field_grid(cfg), cfg.arena_size
    corners = [(0.01, 0.01), (L - 0.01, 0.01), (0.01, L - 0.01), (L - 0.01, L - 0.01)]
    got = landscapes.sample(cfg, grid, np.array(corners))
    assert list(got) == [MAP[0, 0], MAP[0, -1], MAP[-1, 0], MAP[-1, -1]] == [10, 30, 100, 120]
    g, mean = read_back(cfg)
    want = [expected_map_value(x, y, MAP) for x, y in POINTS]
    np.testing.assert_allclose(g, want, atol=2e-4)
    assert want[3] == 100 and want[0] == 10 and want[2] == 30  # (9.5, 0.5): the last column
    np.testing.assert_allclose(mean, np.mean(want) / 255, atol=1e-6)


@pytest.mark.parametrize("L", [10.0, 30.0])
def test_resampling_reads_the_map_cell_that_holds_the_cell_centre(tmp_path, L):
    """docs/model.md §1: a 50 x 50 map over an L arena of n = 25 L cells: grid cell (i, j)
    reads file row 49 - floor(j / k) (row floor(j / k) with "lower") and column floor(i / k),
    k = n / 50 grid cells per map cell (5 in 10 m, 15 in 30 m)."""
    r, c = np.meshgrid(np.arange(50), np.arange(50), indexing="ij")
    by_row, by_col = save(5 * r, tmp_path / "rows.png"), save(5 * c, tmp_path / "cols.npy")
    n = int(L / 0.04)
    k = n // 50
    j = np.arange(n)
    for origin, file_row in (("upper", 49 - j // k), ("lower", j // k)):
        grid = field_grid(map_cfg(by_row, map_origin=origin, arena_size=L))
        assert grid.shape == (n, n) and np.array_equal(grid, np.tile(5.0 * file_row[:, None], n))
        grid = field_grid(map_cfg(by_col, map_origin=origin, arena_size=L))
        assert np.array_equal(grid, np.tile(5.0 * (j // k), (n, 1)))


def test_resampling_of_a_grid_sized_and_a_non_square_map(tmp_path):
    """A 250 x 250 map in 10 m is read cell for cell (flipped: row 0 is the top); the 4 x 3
    MAP is stretched, each axis apart: its columns end at x = 10/3 and 20/3, its rows at 2.5,
    5 and 7.5 (for the cells whose centres are not on those lines)."""
    arr = np.random.default_rng(5).integers(0, 256, (250, 250), dtype=np.uint8)
    assert np.array_equal(field_grid(map_cfg(save(arr, tmp_path / "g.npy"))), arr[::-1])
    grid = field_grid(map_cfg(save(MAP, tmp_path / "m.png")))
    # columns: cell 82 (centre 3.30 m) in column 0, 83 (3.34) in 1, 166 (6.66) in 1, 167 in 2
    assert list(grid[0, [82, 83, 166, 167]]) == [100, 110, 110, 120]
    # rows (y up): cell 61 (centre 2.46 m) in the bottom row, 62 (2.50, on the line) and 63 in
    # the next; 186 (7.46) in the third, 187 (7.50) and 188 in the top row
    assert list(grid[[61, 62, 63, 186, 187, 188], 0]) == [100, 70, 70, 40, 10, 10]


@pytest.mark.parametrize(("L", "n"), [(10.0, 100), (10.0, 500), (30.0, 300), (45.0, 2000)])
def test_a_centre_on_a_boundary_between_map_cells_reads_the_one_above(tmp_path, L, n):
    """Where a map-cell boundary falls on a grid-cell centre (every other centre of a 100 x 100
    map in 10 m), the cell reads the map cell above (or to the right of) it, as the half-open
    cells [k L / n, (k + 1) L / n) say, every time: float64 rounding of (j + 1/2) 0.04 n / L
    put some in the cell below (2 of 50 for 100 rows, 16 of 250 for 500)."""
    r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    by_row, by_col = save(r / 8.0, tmp_path / "rows.npy"), save(c / 8.0, tmp_path / "cols.npy")
    cells = int(L / 0.04)
    want = np.array([map_cell(k, n, L) for k in range(cells)])
    ties = [k for k in range(cells) if (Fraction(2 * k + 1, 50) * n / Fraction(L)).denominator == 1]
    assert len(ties) >= cells // 10  # the case is there
    rows = field_grid(map_cfg(by_row, arena_size=L, map_origin="lower"))[:, 0] * 8
    cols = field_grid(map_cfg(by_col, arena_size=L))[0] * 8
    assert np.array_equal(rows, want) and np.array_equal(cols, want)
    up = field_grid(map_cfg(by_row, arena_size=L))[:, 0] * 8  # "upper": file row n - 1 - k
    assert np.array_equal(up, n - 1 - want)


def test_bad_map_origin_is_one_line_naming_the_field(tmp_path):
    path = save(MAP, tmp_path / "field.npy")
    for bad in ("bottom", "Upper", None, 0):
        with pytest.raises(ValueError, match="^map_origin: expected one of upper, lower, got "):
            map_cfg(path, map_origin=bad)
    toml = tmp_path / "sim.toml"
    toml.write_text(f'landscape = "map"\nmap_file = "{path}"\nmap_origin = "bottom"\n')
    with pytest.raises(ValueError) as exc:
        SimConfig.from_toml(toml)
    assert str(exc.value) == "map_origin: expected one of upper, lower, got 'bottom'"
    with pytest.raises(ValueError, match="^map_origin: expected one of upper, lower, got 'x'$"):
        landscapes.load_map(path, "x")


def test_map_origin_round_trips_and_old_configs_read_upper(tmp_path):
    """map_origin is stored with the model (to_dict / to_json); a config written before it
    existed (no key) reads the default, "upper"."""
    cfg = map_cfg(save(MAP, tmp_path / "field.npy"), map_origin="lower")
    assert json.loads(cfg.to_json())["map_origin"] == "lower"
    assert SimConfig.from_dict(json.loads(cfg.to_json())) == cfg
    old = cfg.to_dict()
    del old["map_origin"]
    assert SimConfig.from_dict(old).map_origin == "upper" and SimConfig.from_dict(old) != cfg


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
