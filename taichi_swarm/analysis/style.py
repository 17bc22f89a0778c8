"""Shared look of every figure of the analysis (docs/model.md §8–9): one colour per arena
kept across all figures, a colour-blind-safe palette (Okabe & Ito 2008), one font family and
size scale, and figures drawn on the non-interactive Agg canvas.

Figures are built as `matplotlib.figure.Figure` objects with an Agg canvas attached, never
through pyplot: they work headless, leak nothing into a pyplot figure registry, and display
in a notebook (after `%matplotlib inline`) like any other figure.
"""

from __future__ import annotations

import functools
import io
import re
import textwrap
import weakref
from collections.abc import Callable, Iterable
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.legend import Legend
from matplotlib.text import Text
from matplotlib.ticker import MaxNLocator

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
    "figure.titlesize": 10.5,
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
    """Run a figure function inside the shared rc settings (fonts, line widths, spines), and fit
    the text of the Figure it returns inside it (`fit_text`)."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with matplotlib.rc_context(RC):
            fig = func(*args, **kwargs)
            if isinstance(fig, Figure):
                fit_text(fig)
            return fig

    return wrapper


MARGIN_PX = 4.0  # at DPI: what every text keeps from the figure's edges


def _texts(fig: Figure) -> list[Text]:
    """The texts a figure function sets (titles, labels, annotations, figure texts), not the
    tick labels (the layout engine keeps those in) nor the legends' (`fit_text` fits them)."""
    found = [t for t in (fig._suptitle, fig._supxlabel, fig._supylabel) if t is not None]
    found += list(fig.texts)
    for ax in fig.axes:
        found += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label]
        found += list(ax.texts)
    return [t for t in found if t.get_visible() and t.get_text()]


def _legends(fig: Figure) -> list[Legend]:
    return [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend() is not None)]


# legend -> (figure or axes, args, kwargs) of the call that made it (`legend`)
_LEGEND_CALLS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def legend(parent, *args, **kwargs) -> Legend:
    """parent.legend(*args, **kwargs) (a Figure's or an Axes'), remembered so that `fit_text`
    can make it again with fewer columns when it is wider than the figure."""
    if "ncol" in kwargs:
        kwargs["ncols"] = kwargs.pop("ncol")
    made = parent.legend(*args, **kwargs)
    _LEGEND_CALLS[made] = (parent, args, kwargs)
    return made


def _fewer_columns(made: Legend) -> bool:
    """Make a legend of `legend` again with one column fewer; False if it cannot."""
    call = _LEGEND_CALLS.get(made)
    if call is None or call[2].get("ncols", 1) <= 1:
        return False
    parent, args, kwargs = call
    made.remove()
    legend(parent, *args, **{**kwargs, "ncols": kwargs["ncols"] - 1})
    return True


def _room(extent, box, ha: str) -> float:
    """Width (px) a text anchored as now (its horizontal alignment) may take inside box."""
    inner_x0, inner_x1 = box.x0 + MARGIN_PX, box.x1 - MARGIN_PX
    if ha == "left":
        return inner_x1 - extent.x0
    if ha == "right":
        return extent.x1 - inner_x0
    centre = (extent.x0 + extent.x1) / 2
    return 2 * min(centre - inner_x0, inner_x1 - centre)


def _wrap(text: Text, width: float, room: float) -> bool:
    """Re-wrap text to about room / width of its longest line; False if it cannot get narrower."""
    words = re.sub(r"[ \t\n]+", " ", text.get_text()).strip()  # no-break spaces stay
    longest = max(len(line) for line in text.get_text().splitlines())
    chars = int(longest * room / width * 0.95)
    if chars < 6 or chars >= longest:
        return False
    wrapped = textwrap.fill(words, chars, break_long_words=False, break_on_hyphens=False)
    if wrapped == text.get_text() or any(line.count("$") % 2 for line in wrapped.splitlines()):
        return False  # no narrower, or a line break inside mathtext ($...$)
    text.set_text(wrapped)
    return True


def _outside(extent, box) -> tuple[float, float]:
    """How far (px) an extent reaches past box's sides (margin kept): horizontally,
    vertically."""
    m = MARGIN_PX
    dx = max(box.x0 + m - extent.x0, extent.x1 - (box.x1 - m), 0.0)
    dy = max(box.y0 + m - extent.y0, extent.y1 - (box.y1 - m), 0.0)
    return dx, dy


def fit_text(fig: Figure, rounds: int = 12) -> Figure:
    """Lay fig out so that every title, label, annotation and legend lies inside it: a legend
    too wide takes fewer columns (then its title and entries wrap), a title or label too wide
    wraps at spaces, and what still does not fit widens (or heightens) the figure. The layout
    engine (constrained layout) then makes room for the new shapes. Measured at the dpi of
    the saved files (DPI): text metrics differ a little from one dpi to another."""
    shown = fig.dpi
    fig.set_dpi(DPI)
    try:
        return _fit_text(fig, rounds)
    finally:
        fig.set_dpi(shown)


def _fit_text(fig: Figure, rounds: int) -> Figure:
    for _ in range(rounds):
        fig.draw_without_rendering()
        renderer = fig.canvas.get_renderer()
        box = fig.bbox
        changed, grow_x, grow_y = False, 0.0, 0.0
        for made in _legends(fig):
            extent = made.get_window_extent(renderer)
            dx, dy = _outside(extent, box)
            grow_y = max(grow_y, dy)
            if dx <= 0:
                continue
            room = box.width - 2 * MARGIN_PX
            title = made.get_title()
            e = title.get_window_extent(renderer)
            if title.get_text() and e.width > room and _wrap(title, e.width, room):
                changed = True
                continue
            if _fewer_columns(made):
                changed = True
                continue
            wrapped = False
            for text in made.get_texts():  # one column: wrap its widest entries
                e = text.get_window_extent(renderer)
                if e.width > room - (extent.width - e.width):
                    wrapped |= _wrap(text, e.width, room - (extent.width - e.width))
            changed |= wrapped
            if not wrapped:
                grow_x = max(grow_x, dx)
        for text in _texts(fig):
            extent = text.get_window_extent(renderer)
            dx, dy = _outside(extent, box)
            grow_y = max(grow_y, dy)
            if dx <= 0:
                continue
            room = _room(extent, box, text.get_horizontalalignment())
            if room > 0 and _wrap(text, extent.width, room):
                changed = True
            else:
                grow_x = max(grow_x, dx)
        if changed:
            continue
        if grow_x <= 0 and grow_y <= 0:
            return fig
        w, h = fig.get_size_inches()
        fig.set_size_inches(w + 2 * grow_x / fig.dpi, h + 2 * grow_y / fig.dpi)
    fig.draw_without_rendering()
    return fig


def new_figure(width: float, height: float, **kwargs) -> Figure:
    """A Figure (inches) on an Agg canvas, with constrained layout unless told otherwise."""
    kwargs.setdefault("layout", "constrained")
    fig = Figure(figsize=(width, height), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def integer_ticks(axis) -> None:
    """Ticks only at whole numbers on an axis of generations or iterations (`ax.xaxis`)."""
    axis.set_major_locator(MaxNLocator(integer=True))


def field_extent(arena: float) -> tuple[float, float, float, float]:
    return (0.0, float(arena), 0.0, float(arena))


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean along the last axis over `window` samples (edges repeat the ends)."""
    from scipy.ndimage import uniform_filter1d

    x = np.asarray(x, dtype=float)
    if window <= 1 or x.shape[-1] < 2:
        return x.copy()
    return uniform_filter1d(x, size=min(int(window), x.shape[-1]), axis=-1, mode="nearest")


WARNING_COLOUR = "#b2182b"


def stamp(fig: Figure, text: str) -> None:
    """A line in red under the figure (its layout makes room), such as "incomplete: 3 of 10
    generations", so that the figure says it wherever it is shown."""
    fig.supxlabel(text, color=WARNING_COLOUR, fontsize=9, fontweight="bold")
    with matplotlib.rc_context(RC):
        fit_text(fig)


def save_figure(fig: Figure, stem: str | Path, formats: Iterable[str] = ("png", "pdf")) -> list:
    """Write fig as stem.png, stem.pdf, ...; returns the paths. Each file is rendered in
    memory and written atomically (`fsio.write_atomic`): a full disk leaves no partial file."""
    stem = Path(stem)
    paths = []
    for fmt in formats:
        path = stem.with_suffix(f".{fmt}")
        fsio.write_atomic(path, figure_bytes(fig, fmt))
        paths.append(path)
    return paths


def figure_bytes(fig: Figure, fmt: str = "png") -> bytes:
    """fig rendered in memory as one file of format fmt (png, pdf, svg)."""
    buf = io.BytesIO()
    with matplotlib.rc_context(RC):
        fig.savefig(buf, format=fmt, dpi=DPI, metadata=_metadata(fmt))
    return buf.getvalue()


def _metadata(fmt: str) -> dict | None:
    # No creation date in PDFs, so that the same data gives the same file.
    return {"CreationDate": None} if fmt == "pdf" else None
