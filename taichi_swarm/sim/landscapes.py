"""Scalar fields G on the 0.04 m grid (SPEC.md section 1).

`field_grid(cfg)` returns the float32 array the simulator samples: element [j, i] (row = y cell,
column = x cell) is G at the centre of cell [0.04 i, 0.04 (i+1)) x [0.04 j, 0.04 (j+1)). A robot
reads the cell that holds its centre and 0 outside [0, L)^2 (`sample`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import SimConfig


def cell_centres(cfg: SimConfig) -> np.ndarray:
    """Centres of the grid cells along one axis, (n_cells,) m, float64."""
    return (np.arange(cfg.n_cells, dtype=np.float64) + 0.5) * cfg.cell_size


def _cone(x: np.ndarray, y: np.ndarray, cx: float, cy: float, radius: float, peak: float):
    return peak * np.maximum(0.0, 1.0 - np.hypot(x - cx, y - cy) / radius)


def load_map(path: str | Path) -> np.ndarray:
    """A user map as float64 (rows = y, row 0 at y = 0), values checked to lie in 0..255.

    `.npy`: a 2-D numeric array, row index = y cell (loaded without pickle). `.png`: a grayscale
    image, row 0 is the top edge (y = L), so it is flipped to put row 0 at y = 0.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if not path.is_file():
        raise ValueError(f"map_file: no such file {str(path)!r} (a .npy or grayscale .png)")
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
        data = np.flipud(data.astype(np.float64))
    else:
        raise ValueError(f"map_file: expected a .npy or .png file, got {str(path)!r}")
    if not np.all(np.isfinite(data)) or data.min() < 0 or data.max() > 255:
        raise ValueError(
            f"map_file: values must be finite and within 0..255, got range "
            f"[{np.nanmin(data)}, {np.nanmax(data)}]"
        )
    return data


def field_grid(cfg: SimConfig) -> np.ndarray:
    """G on the grid, (n_cells, n_cells) float32, [j, i] = (y cell, x cell), values 0..field_max."""
    L = cfg.arena_size
    xc = cell_centres(cfg)
    x, y = np.meshgrid(xc, xc)  # x varies along columns, y along rows
    if cfg.landscape == "circle":
        g = _cone(x, y, L / 2, L / 2, L / 2, cfg.field_max)
    elif cfg.landscape == "linear":
        g = cfg.field_max * x / L
    elif cfg.landscape == "bimodal":
        g = np.zeros_like(x)
        for (fx, fy), peak in zip(cfg.bimodal_centres, cfg.bimodal_peaks, strict=True):
            g = np.maximum(g, _cone(x, y, fx * L, fy * L, L / 2, peak))
    else:  # "map": nearest-neighbour resampling of the user's array onto the grid
        data = load_map(cfg.map_file)
        rows = np.minimum((xc / L * data.shape[0]).astype(np.int64), data.shape[0] - 1)
        cols = np.minimum((xc / L * data.shape[1]).astype(np.int64), data.shape[1] - 1)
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
