"""One RGB frame of up to 16 swarms over their field (docs/envs.md "Rendering"): tiles of
`TILE` pixels in a grid of ceil(sqrt(n)) columns, the field in viridis with y up, each robot a
white disc of its radius (at least 2 pixels) with a dark tick along its heading."""

from __future__ import annotations

import math

import numpy as np

TILE = 160  # pixels per swarm tile
MAX_TILES = 16


def field_image(grid: np.ndarray, size: int = TILE) -> np.ndarray:
    """(size, size, 3) uint8: the field grid (rows = y, columns = x, as `landscapes` stores it)
    in viridis, y up, resampled to size x size by nearest cell."""
    from matplotlib import colormaps

    g = np.asarray(grid, np.float64)
    span = np.ptp(g)
    norm = (g - g.min()) / span if span > 0 else np.zeros_like(g)
    rows = (np.arange(size) * g.shape[0] // size)[::-1]  # image row 0 is the top: y = L
    cols = np.arange(size) * g.shape[1] // size
    rgb = colormaps["viridis"](norm[np.ix_(rows, cols)])[..., :3]
    return (rgb * 255).astype(np.uint8)


def draw_robots(tile: np.ndarray, positions: np.ndarray, headings: np.ndarray, arena: float,
                radius: float) -> None:  # fmt: skip
    """Robots (N, 2) m and headings (N,) rad onto a tile (size, size, 3), in place."""
    size = tile.shape[0]
    scale = size / arena
    rp = max(2.0, radius * scale)
    yy, xx = np.mgrid[0:size, 0:size]
    for (x, y), h in zip(positions, headings, strict=True):
        cx, cy = x * scale, size - y * scale  # y up
        lo_x, hi_x = int(max(cx - rp - 1, 0)), int(min(cx + rp + 2, size))
        lo_y, hi_y = int(max(cy - rp - 1, 0)), int(min(cy + rp + 2, size))
        if lo_x >= hi_x or lo_y >= hi_y:
            continue
        wx, wy = xx[lo_y:hi_y, lo_x:hi_x], yy[lo_y:hi_y, lo_x:hi_x]
        disc = (wx + 0.5 - cx) ** 2 + (wy + 0.5 - cy) ** 2 <= rp * rp
        tile[lo_y:hi_y, lo_x:hi_x][disc] = 255
        for s in np.linspace(0.0, rp, max(2, int(rp) + 1)):  # the heading tick
            px, py = int(cx + s * math.cos(h)), int(cy - s * math.sin(h))
            if 0 <= px < size and 0 <= py < size:
                tile[py, px] = (40, 40, 40)


def frame(grid: np.ndarray, positions: np.ndarray, headings: np.ndarray, arena: float,
          radius: float, tile: int = TILE) -> np.ndarray:  # fmt: skip
    """(rows * tile, cols * tile, 3) uint8: the first MAX_TILES swarms of positions (S, N, 2)
    and headings (S, N), each over the field grid; unused tiles black."""
    n = min(positions.shape[0], MAX_TILES)
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    out = np.zeros((rows * tile, cols * tile, 3), np.uint8)
    background = field_image(grid, tile)
    for s in range(n):
        r, c = divmod(s, cols)
        t = background.copy()
        draw_robots(t, positions[s], headings[s], arena, radius)
        out[r * tile : (r + 1) * tile, c * tile : (c + 1) * tile] = t
    return out
