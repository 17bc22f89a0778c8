"""Scalar fields G on the 0.04 m grid (docs/model.md §1; the follow-ups' maps of
docs/followups.md; changing fields, docs/model.md "Changing fields").

`field_grid(cfg)` returns the float32 array the simulator samples: element [j, i] (row = y cell,
column = x cell) is G at the centre of cell [0.04 i, 0.04 (i+1)) x [0.04 j, 0.04 (j+1)). A robot
reads the cell that holds its centre and 0 outside [0, L)^2 (`sample`). `switch_grid(cfg)` is
the field that replaces it at switch_time; `field_offset(cfg, t)` how far a moving map has
been translated at time t, so that G_t(p) = G_0(p - offset(t)) (`sample_at`).

A user map (`load_map`) is a picture of the arena seen from above, .npy or .png alike: column 0
at x = 0, row 0 at the top edge y = L (map_origin = "upper") or at y = 0 ("lower"). Of H rows
and W columns, it is stretched over [0, L)^2 and resampled by nearest cell: grid cell (i, j)
reads the map cell holding its centre, y-up row min(floor((j + 1/2) cell_size H / L), H - 1)
and column min(floor((i + 1/2) cell_size W / L), W - 1); a centre on a boundary between map
cells reads the one above or to the right of it (`map_index`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..config import MAP_ORIGINS, SimConfig, check_choice, check_file
from . import hostmath


def cell_centres(cfg: SimConfig) -> np.ndarray:
    """Centres of the grid cells along one axis, (n_cells,) m, float64."""
    return (np.arange(cfg.n_cells, dtype=np.float64) + 0.5) * cfg.cell_size


def _cone(x: np.ndarray, y: np.ndarray, cx: float, cy: float, radius: float, peak: float):
    return peak * np.maximum(0.0, 1.0 - np.hypot(x - cx, y - cy) / radius)


def load_map(path: str | Path, origin: str = "upper") -> np.ndarray:
    """A user map as float64 with row 0 at y = 0 (rows = y, columns = x), values checked to lie
    in 0..255.

    Both formats are one picture of the arena seen from above, column 0 at x = 0: a `.npy` 2-D
    numeric array (loaded without pickle) and a grayscale `.png`. `origin` (`map_origin`) says
    where the file's row 0 lies: "upper", the top edge y = L (as an image viewer or
    `imshow(arr)` shows it), so the rows are flipped; "lower", y = 0 (row = y cell), kept.
    """
    check_choice("map_origin", origin, MAP_ORIGINS)
    path = Path(path)
    suffix = path.suffix.lower()
    check_file("map_file", path, " (a .npy or grayscale .png)")
    if suffix == ".npy":
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # numpy raises several types for malformed files
            raise ValueError(f"map_file: {path} is not a readable .npy array ({exc})") from None
        if data.ndim != 2 or data.dtype.kind not in "biuf" or min(data.shape) < 1:
            raise ValueError(
                f"map_file: expected a non-empty 2-D numeric array, got shape {data.shape} "
                f"of {data.dtype}"
            )
        data = data.astype(np.float64)
    elif suffix == ".png":
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(path) as img:
                img.load()
                if img.mode not in ("L", "I;16", "I", "LA", "1"):
                    raise ValueError(
                        f"map_file: expected a grayscale PNG (mode L), got mode {img.mode}"
                    )
                data = np.asarray(img.convert("L") if img.mode in ("LA", "1") else img)
        except (UnidentifiedImageError, OSError, SyntaxError) as exc:
            raise ValueError(f"map_file: {path} is not a readable PNG ({exc})") from None
        data = data.astype(np.float64)
    else:
        raise ValueError(f"map_file: expected a .npy or .png file, got {str(path)!r}")
    if not np.all(np.isfinite(data)) or data.min() < 0 or data.max() > 255:
        raise ValueError(
            f"map_file: values must be finite and within 0..255, got range "
            f"[{np.nanmin(data)}, {np.nanmax(data)}]"
        )
    return np.flipud(data) if origin == "upper" else data


def map_index(centres: np.ndarray, L: float, n: int) -> np.ndarray:
    """The map cell (of n along an axis, stretched over [0, L)) that holds each grid-cell
    centre c: min(floor(c n / L), n - 1), the cell [k L / n, (k + 1) L / n) half-open like the
    grid's own. A centre on a boundary between two map cells (every other centre of a 100-cell
    map in 10 m) reads the one above it: the 1e-9 absorbs float64's rounding of c n / L, which
    put 2 of those 50 centres in the cell below (16 of 250 for a 500-cell map)."""
    k = np.floor(centres / L * n + 1e-9).astype(np.int64)
    return np.minimum(k, n - 1)


# The authors' bimodal map: exponential peaks of decay length 7.5 m in their 30 m arena; here
# 7.5 m x L / 30, so the map keeps its shape in every arena as the cones do (docs/model.md).
BIMODAL_EQUAL_DECAY = 0.25  # fraction of L
BIMODAL_EQUAL_PEAKS = ((0.5, 0.25), (0.5, 0.75))  # (x, y) fractions of L


def field_grid(cfg: SimConfig) -> np.ndarray:
    """G on the grid, (n_cells, n_cells) float32, [j, i] = (y cell, x cell), values 0..field_max."""
    return _grid(cfg, cfg.landscape, cfg.map_file)


def switch_grid(cfg: SimConfig) -> np.ndarray:
    """The field of cfg.switch_landscape on the same grid (as `field_grid`)."""
    if cfg.switch_landscape is None:
        raise ValueError("switch_landscape: unset, so there is no second field")
    return _grid(cfg, cfg.switch_landscape, cfg.switch_map_file)


def _grid(cfg: SimConfig, landscape: str, map_file: str | None) -> np.ndarray:
    L = cfg.arena_size
    xc = cell_centres(cfg)
    x, y = np.meshgrid(xc, xc)  # x varies along columns, y along rows
    if landscape == "circle":
        g = _cone(x, y, L / 2, L / 2, L / 2, cfg.field_max)
    elif landscape == "linear":
        g = cfg.field_max * x / L
    elif landscape == "bimodal":
        g = np.zeros_like(x)
        for (fx, fy), peak in zip(cfg.bimodal_centres, cfg.bimodal_peaks, strict=True):
            g = np.maximum(g, _cone(x, y, fx * L, fy * L, L / 2, peak))
    elif landscape == "circle_corner":  # a cone of radius L on the (0, 0) corner
        g = _cone(x, y, 0.0, 0.0, L, cfg.field_max)
    elif landscape == "bimodal_equal":  # min-max normalised over the grid, as the authors did
        decay = BIMODAL_EQUAL_DECAY * L
        s = sum(
            hostmath.exp(-np.hypot(x - fx * L, y - fy * L) / decay)
            for fx, fy in BIMODAL_EQUAL_PEAKS
        )
        g = cfg.field_max * (s - s.min()) / (s.max() - s.min())
    elif landscape == "linear_falling":  # the authors' linear: 255 at x = 0, 0 at x = L
        g = cfg.field_max * (1.0 - x / L)
    elif landscape == "linear_sym":  # a tent in x, 255 at x = L / 2
        g = cfg.field_max * np.maximum(0.0, 1.0 - np.abs(x - L / 2) / (L / 2))
    else:  # "map": nearest-cell resampling of the user's array onto the grid (`map_index`)
        data = load_map(map_file, cfg.map_origin)
        rows, cols = (map_index(xc, L, n) for n in data.shape)
        g = data[np.ix_(rows, cols)] * (cfg.field_max / 255.0)
    return np.ascontiguousarray(g, dtype=np.float32)


def sample(cfg: SimConfig, grid: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """G at positions (..., 2) m: the value of the cell holding each point, 0 outside [0, L)^2."""
    p = np.asarray(positions, dtype=np.float64)
    x, y = p[..., 0], p[..., 1]
    inside = (x >= 0) & (x < cfg.arena_size) & (y >= 0) & (y < cfg.arena_size)
    n = grid.shape[0]
    i = np.clip(np.floor(np.where(inside, x, 0) / cfg.cell_size).astype(np.int64), 0, n - 1)
    j = np.clip(np.floor(np.where(inside, y, 0) / cfg.cell_size).astype(np.int64), 0, n - 1)
    return np.where(inside, grid[j, i].astype(np.float64), 0.0)


def field_offset(cfg: SimConfig, t) -> np.ndarray:
    """How far the moving map has been translated at times t (s since the reset): (..., 2) m.

    "line": speed t (cos h, sin h), h = field_heading. "circle": the map sets off along h and
    turns counter-clockwise on a circle of radius R = field_orbit, at the same speed:
    R (sin(h + w t) - sin h, cos h - cos(h + w t)), w = speed / R. "none": zero."""
    t = np.asarray(t, dtype=np.float64)
    v, h = cfg.field_speed, cfg.field_heading
    if cfg.field_motion == "line":
        dx, dy = v * t * math.cos(h), v * t * math.sin(h)
    elif cfg.field_motion == "circle":
        r = cfg.field_orbit
        a = h + v * t / r
        dx, dy = r * (hostmath.sin(a) - math.sin(h)), r * (math.cos(h) - hostmath.cos(a))
    else:
        dx = dy = np.zeros_like(t)
    return np.stack(np.broadcast_arrays(dx, dy), axis=-1)


def period_offsets(cfg: SimConfig, first: int, n: int) -> np.ndarray:
    """`field_offset` at the periods first .. first + n - 1 since the reset, (n, 2) float64."""
    return field_offset(cfg, (first + np.arange(n)) * cfg.control_period)


def sample_at(cfg: SimConfig, positions: np.ndarray, period: int, grids=None) -> np.ndarray:
    """G at positions (..., 2) m as sensed in `period` (counted from the reset): the switched
    field from cfg.switch_period on, its map translated by `field_offset` at period x
    control_period. grids: (first, second) as from `field_grid` / `switch_grid` (second may be
    None without a switch), built when None."""
    second = cfg.switch_landscape is not None and period >= cfg.switch_period
    if grids is None:
        grids = (None if second else field_grid(cfg), switch_grid(cfg) if second else None)
    p = np.asarray(positions, dtype=np.float64)
    if cfg.field_motion != "none":
        p = p - field_offset(cfg, period * cfg.control_period)
    return sample(cfg, grids[1] if second else grids[0], p)
