"""The in-page replay of a collective-behaviour recording (docs/model.md §3 and §8): the swarm
over its field in one canvas per arena, with play/pause, a time slider and the repetition to
show, as self-contained HTML (no network needed: the data, the field images and the script are
inside the page).

`replay_data` thins a `behaviour.h5` (every `every`-th recorded period, the first
`repetitions` recordings) into a JSON-able payload: positions and headings as little-endian
float32 in base64, the order Φ and the mean field f_t per frame, and each arena's field as a PNG
(grey, as in the behaviour figures; a changing field as one image per field state).
`replay_fragment` turns it into the HTML the report embeds, `write_replay` into a page of its
own (`taichi-swarm animate BEHAVIOUR_H5 --out replay.html`).

The page's script (replay.js, beside this module) exposes `window.taichiSwarmReplay` with
`frame()`, `frames`, `playing()`, `play()`, `pause()` and `seek(k)`, which the browser test
drives.
"""

from __future__ import annotations

import base64
import html
import io
import json
from importlib import resources
from pathlib import Path

import numpy as np

from ..config import fail, is_int
from ..study import fsio
from .loaders import behaviour_arenas, load_behaviour, sim_config_of
from .style import FIELD_CMAP, arena_colour

FIELD_PIXELS = 320  # side of each field image, px
MAX_FIELD_IMAGES = 24  # a changing field: at most this many images over the recording


def _b64(values: np.ndarray) -> str:
    return base64.b64encode(np.ascontiguousarray(values, dtype="<f4").tobytes()).decode("ascii")


def _png_uri(rgba: np.ndarray) -> str:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgba, mode="RGBA").save(buf, format="PNG", optimize=True)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _view(cfg, positions: np.ndarray) -> tuple[float, float, float]:
    """(x0, y0, side) m of the square shown: the arena, grown to hold every recorded position
    (an arena without walls lets robots leave it)."""
    L = cfg.arena_size
    pts = positions.reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo = np.minimum(pts.min(axis=0), 0.0) if len(pts) else np.zeros(2)
    hi = np.maximum(pts.max(axis=0), L) if len(pts) else np.full(2, L)
    side = float((hi - lo).max()) * (1.0 if np.all(lo >= 0) and np.all(hi <= L) else 1.05)
    centre = (lo + hi) / 2
    return float(centre[0] - side / 2), float(centre[1] - side / 2), side


def _field_images(cfg, view: tuple[float, float, float], periods: np.ndarray) -> list[dict]:
    """[{"from_frame": k, "src": PNG data URI}]: the field over the view, row 0 at the top (y up),
    once for a still field, at up to MAX_FIELD_IMAGES frames for a changing one."""
    from .figures_behaviour import field_grids, field_image

    x0, y0, side = view
    grids = field_grids(cfg)
    frames = [0]
    if cfg.field_changes:
        frames = sorted(set(np.linspace(0, len(periods) - 1, MAX_FIELD_IMAGES).astype(int)))
    out = []
    for k in frames:
        g = field_image(cfg, (x0, x0 + side), (y0, y0 + side), FIELD_PIXELS,
                        int(periods[k]), grids)  # fmt: skip
        rgba = (FIELD_CMAP(np.clip(g / cfg.field_max, 0, 1)) * 255).astype(np.uint8)
        out.append({"from_frame": int(k), "src": _png_uri(rgba[::-1])})  # row 0: the top
    return out


def check_thinning(every, repetitions, every_flag: str = "--replay-every") -> None:
    """One-line errors for a bad frame stride or number of recordings (None: all)."""
    if not (is_int(every) and every >= 1):
        fail(every_flag, "a frame stride >= 1 (recorded periods)", every)
    if repetitions is not None and not (is_int(repetitions) and repetitions >= 1):
        fail("--replay-repetitions", "a number of recordings >= 1", repetitions)


def replay_data(
    behaviour,
    arenas=None,
    every: int = 10,
    repetitions: int | None = 1,
    every_flag: str = "--replay-every",
) -> dict:
    """The replay's payload from a behaviour.h5 (or its folder): every arena recorded (or
    those of `arenas`, m), each with its first `repetitions` recordings (None: all) thinned
    to every `every`-th period. Per arena: arena (m), walls, robot_radius (m), dt (s between
    frames), view [x0, y0, side] (m), fields (PNG per field state), frames F, robots N,
    repetitions R, positions (R, F, N, 2) and headings (R, F, N) float32 base64, order and
    mean_field (R, F) as lists, and the best controller's run and fitness."""
    check_thinning(every, repetitions, every_flag)
    have = behaviour_arenas(behaviour)
    chosen = have if arenas is None else [float(a) for a in arenas]
    out = []
    for arena in chosen:
        ds = load_behaviour(behaviour, arena)
        cfg = sim_config_of(ds)
        R = (
            ds.sizes["repetition"]
            if repetitions is None
            else min(repetitions, ds.sizes["repetition"])
        )
        idx = np.arange(0, ds.sizes["time"], every)
        pos = ds.positions.values[:R, idx]
        head = ds.headings.values[:R, idx]
        view = _view(cfg, pos)
        out.append({
            "arena": float(arena),
            "label": f"{arena:g} m",
            "colour": arena_colour(arena, have),
            "walls": bool(cfg.walls),
            "robot_radius": float(cfg.robot_radius),
            "dt": float(every * cfg.control_period),
            "view": list(view),
            "fields": _field_images(cfg, view, idx),
            "frames": int(len(idx)),
            "robots": int(pos.shape[2]),
            "repetitions": int(R),
            "positions": _b64(pos),
            "headings": _b64(head),
            "order": np.round(ds.order.values[:R, idx], 4).tolist(),
            "mean_field": np.round(ds.mean_field.values[:R, idx], 4).tolist(),
            "run": int(ds.attrs["run"]),
            "evolution_fitness": float(ds.attrs["evolution_fitness"]),
        })  # fmt: skip
    return {"every": int(every), "arenas": out}


def _script() -> str:
    return resources.files(__package__).joinpath("replay.js").read_text(encoding="utf-8")


STYLE = """
.tsr { font: 14px system-ui, sans-serif; }
.tsr-controls { display: flex; gap: .6em; align-items: center; flex-wrap: wrap; margin: .4em 0; }
.tsr-controls input[type=range] { flex: 1; min-width: 12em; }
.tsr-arenas { display: flex; gap: 1em; flex-wrap: wrap; }
.tsr-arena figure { margin: 0; }
.tsr-arena canvas { border: 1px solid #999; width: 320px; height: 320px; }
.tsr-arena figcaption { font-variant-numeric: tabular-nums; }
"""


def replay_fragment(data: dict) -> str:
    """The replay as an HTML fragment: its style, controls, canvases, payload and script."""
    payload = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    arenas = "".join(
        f'<div class="tsr-arena"><figure><canvas width="640" height="640" '
        f'data-arena="{a["arena"]:g}"></canvas><figcaption>{html.escape(a["label"])}: '
        f'<span class="tsr-caption"></span></figcaption></figure></div>'
        for a in data["arenas"]
    )
    R = max((a["repetitions"] for a in data["arenas"]), default=1)
    options = "".join(f'<option value="{r}">{r}</option>' for r in range(R))
    return (
        f"<style>{STYLE}</style>"
        '<div class="tsr" id="taichi-swarm-replay">'
        '<div class="tsr-controls">'
        '<button type="button" id="tsr-play">play</button>'
        '<input type="range" id="tsr-slider" min="0" max="0" value="0" step="1" '
        'aria-label="time">'
        '<span id="tsr-time">t = 0.0 s</span>'
        '<label>speed <select id="tsr-speed"><option value="1">1×</option>'
        '<option value="5">5×</option><option value="10" selected>10×</option>'
        '<option value="30">30×</option><option value="100">100×</option></select></label>'
        f'<label>repetition <select id="tsr-repetition">{options}</select></label>'
        "</div>"
        f'<div class="tsr-arenas">{arenas}</div>'
        f'<script type="application/json" id="tsr-data">{payload}</script>'
        f"<script>{_script()}</script>"
        "</div>"
    )


def write_replay(behaviour, out: str | Path, arenas=None, every: int = 10,
                 repetitions: int | None = 1, title: str | None = None,
                 every_flag: str = "--replay-every") -> Path:  # fmt: skip
    """Write the replay of a behaviour.h5 as a page of its own (atomically); returns out."""
    out = Path(out)
    data = replay_data(behaviour, arenas, every, repetitions, every_flag)
    title = title or f"Replay: {behaviour}"
    page = (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{html.escape(str(title))}</title></head><body>"
        f"<h1>{html.escape(str(title))}</h1>{replay_fragment(data)}</body></html>\n"
    )
    fsio.write_atomic(out, page.encode("utf-8"))
    return out


__all__ = ["replay_data", "replay_fragment", "write_replay", "check_thinning"]
