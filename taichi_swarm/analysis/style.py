"""Shared look of every figure of the analysis (SPEC.md sections 8-9): one colour per arena
kept across all figures, a colour-blind-safe palette (Okabe & Ito 2008), one font family and
size scale, and figures drawn on the non-interactive Agg canvas.

Figures are built as `matplotlib.figure.Figure` objects with an Agg canvas attached, never
through pyplot: they work headless, leak nothing into a pyplot figure registry, and display
in a notebook (after `%matplotlib inline`) like any other figure.
"""

from __future__ import annotations

import functools
import io
from collections.abc import Callable, Iterable
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure

from ..study import fsio

# Okabe-Ito palette (https://jfly.uni-koeln.de/color/), colour-blind safe.
OKABE_ITO = {
    "orange": "#E69F00",
    "sky_blue": "#56B4E9",
    "bluish_green": "#009E73",
    "yellow": "#F0E442",
    "blue": "#0072B2",
    "vermillion": "#D55E00",
    "reddish_purple": "#CC79A7",
    "black": "#000000",
}
# The study's arenas get fixed colours; any other arena the next unused colour, in size order.
ARENA_COLOURS = {
    10.0: OKABE_ITO["blue"],
    30.0: OKABE_ITO["bluish_green"],
    45.0: OKABE_ITO["orange"],
}
_SPARE = [OKABE_ITO[k] for k in ("reddish_purple", "sky_blue", "yellow", "black")]
MEAN_COLOUR = OKABE_ITO["vermillion"]  # "means as red dots"
# The scalar field behind swarms and trajectories: white (G = 0) to mid grey (G = G_max), so
# coloured robots, black start and white end markers all stay visible on it.
FIELD_CMAP = LinearSegmentedColormap.from_list("field_grey", ["#ffffff", "#8c8c8c"])
# The environment figure shows the field alone: a perceptually uniform sequential map.
LANDSCAPE_CMAP = "cividis"

RC = {
    "font.family": "DejaVu Sans",
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "legend.frameon": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.linewidth": 0.8,
    "lines.linewidth": 1.4,
    "figure.dpi": 100,
    "savefig.dpi": 200,
    "image.origin": "lower",
    "mathtext.default": "regular",
}

DPI = 200  # PNG resolution of saved figures


def arena_colour(arena: float, arenas: Iterable[float] = ()) -> str:
    """The colour of an arena (m): fixed for 10, 30 and 45 m; others by rank among `arenas`."""
    arena = float(arena)
    if arena in ARENA_COLOURS:
        return ARENA_COLOURS[arena]
    others = sorted({float(a) for a in arenas if float(a) not in ARENA_COLOURS} | {arena})
    return _SPARE[others.index(arena) % len(_SPARE)]


def arena_label(arena: float) -> str:
    return f"{float(arena):g} m"


def styled(func: Callable) -> Callable:
    """Run a figure function inside the shared rc settings (fonts, line widths, spines)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(RC):
            return func(*args, **kwargs)

    return wrapper


def new_figure(width: float, height: float, **kwargs) -> Figure:
    """A Figure (inches) on an Agg canvas, with constrained layout unless told otherwise."""
    kwargs.setdefault("layout", "constrained")
    fig = Figure(figsize=(width, height), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def field_extent(arena: float) -> tuple[float, float, float, float]:
    return (0.0, float(arena), 0.0, float(arena))


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean along the last axis over `window` samples (edges repeat the ends)."""
    from scipy.ndimage import uniform_filter1d

    x = np.asarray(x, dtype=float)
    if window <= 1 or x.shape[-1] < 2:
        return x.copy()
    return uniform_filter1d(x, size=min(int(window), x.shape[-1]), axis=-1, mode="nearest")


def significance_mark(p: float) -> str:
    """* p < 0.05, ** p < 0.01, *** p < 0.001, ns otherwise."""
    if not np.isfinite(p):
        return "ns"
    return "***" if p < 0.001 else "**" if p < 0.01 else "*" if p < 0.05 else "ns"


WARNING_COLOUR = "#b2182b"


def stamp(fig: Figure, text: str) -> None:
    """A line in red under the figure (its layout makes room), such as "incomplete: 3 of 10
    generations", so that the figure says it wherever it is shown."""
    fig.supxlabel(text, color=WARNING_COLOUR, fontsize=9, fontweight="bold")


def save_figure(fig: Figure, stem: str | Path, formats: Iterable[str] = ("png", "pdf")) -> list:
    """Write fig as stem.png, stem.pdf, ...; returns the paths. Each file is rendered in
    memory and written atomically (`fsio.write_atomic`): a full disk leaves no partial file."""
    stem = Path(stem)
    paths = []
    for fmt in formats:
        path = stem.with_suffix(f".{fmt}")
        buf = io.BytesIO()
        with matplotlib.rc_context(RC):
            fig.savefig(buf, format=fmt, dpi=DPI, metadata=_metadata(fmt))
        fsio.write_atomic(path, buf.getbuffer())
        paths.append(path)
    return paths


def _metadata(fmt: str) -> dict | None:
    # No creation date in PDFs, so that the same data gives the same file.
    return {"CreationDate": None} if fmt == "pdf" else None
