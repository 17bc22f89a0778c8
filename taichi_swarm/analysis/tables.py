"""The comparison table: this experiment's numbers beside the study's (docs/model.md §9),
as Markdown, with a verdict per row.

Rows: the final best fitness per arena (mean ± sd over runs) and the order of the arenas
with Mann-Whitney U between them (docs/model.md §8); flexibility (which controller is the most
even across arenas, does the 10 m one drop in larger arenas); scalability (which N has the
highest mean and which the lowest spread); collective behaviour (is f_t rising at the peaks of
order, are collisions highest at the start and in the smallest arena). A row whose data is
missing says so instead of failing.
"""

from __future__ import annotations

import itertools

import numpy as np
import xarray as xr

from ..study.stats import mann_whitney
from . import study_numbers as study
from .figures_behaviour import PEAK_PROMINENCE, PEAK_RELATIVE, order_peaks, smoothing
from .figures_evolution import final_best
from .style import moving_average

START_FRACTION = 0.1  # "the start": the first tenth of a recording


def _verdict(ok: bool | None) -> str:
    return "—" if ok is None else "yes" if ok else "no"


def _ms(x: np.ndarray) -> str:
    sd = float(np.std(x, ddof=1)) if len(x) > 1 else 0.0
    return f"{float(np.mean(x)):.3f} ± {sd:.3f}"


def evolution_rows(evo: xr.Dataset | None) -> list[tuple[str, str, str, str]]:
    if evo is None:
        return [("final best fitness", "not available (no run logs)", "see docs/model.md §9", "—")]
    finals = {a: f for a, f in final_best(evo).items() if len(f)}
    G, dur = evo.sizes["generation"], evo.attrs.get("duration", float("nan"))
    rows = []
    curves = study.study_curves()
    for arena, f in finals.items():
        # like with like: our best-so-far against the study's logged best-so-far at the same
        # generation (its 30 runs); the paper's text (a different statistic) as a note
        cell = f"{_ms(f)} ({len(f)} runs, {G} generations, {dur:g} s)"
        ref, ok = "—", None
        if arena in curves and G <= len(curves[arena]["best_so_far_mean"]):
            m = curves[arena]["best_so_far_mean"][G - 1]
            sd = curves[arena]["best_so_far_sd"][G - 1]
            ref = f"{m:.3f} ± {sd:.3f} (logged best-so-far, 30 runs, generation {G - 1})"
            if G == study.GENERATIONS:
                p = mann_whitney(f, curves[arena]["best_so_far_final"])["p_value"]
                paper = study.PAPER_FINAL_BEST[arena]
                ref += f"; Mann–Whitney p = {p:.2g}; paper's text {paper[0]:.2f}"
                ok = abs(float(np.mean(f)) - m) <= 0.03 and p > 0.05
        rows.append((f"best fitness after {G} generations, {arena:g} m", cell, ref, _verdict(ok)))
    order = sorted(finals, key=lambda a: -float(np.mean(finals[a])))
    pvals = {
        (a, b): mann_whitney(finals[a], finals[b])["p_value"]
        for a, b in itertools.combinations(sorted(finals), 2)
        if len(finals[a]) > 1 and len(finals[b]) > 1
    }
    tests = "; ".join(f"{a:g} vs {b:g} m p = {p:.2g}" for (a, b), p in pvals.items())
    cell = " > ".join(f"{a:g} m" for a in order) + (f" (Mann–Whitney {tests})" if tests else "")
    ok = order == sorted(finals) and bool(pvals) and all(p < 0.05 for p in pvals.values())
    ok = ok if len(finals) > 1 else None  # one arena: no ranking to compare
    rows.append(
        ("ranking of the arenas by final best fitness", cell, study.FINDINGS["order"], _verdict(ok))
    )
    return rows


def flexibility_rows(cv: xr.Dataset | None) -> list[tuple[str, str, str, str]]:
    if cv is None:
        return [("flexibility", "not available (no crossval.h5)", study.FINDINGS["even"], "—")]
    means = cv.fitness.mean("repetition")
    spread = {
        float(a): float(means.sel(controller_arena=a).std(ddof=0))
        for a in cv.controller_arena.values
    }
    even = min(spread, key=spread.get)
    cell = (
        f"{even:g} m controller (sd of its means over test arenas: "
        + ", ".join(f"{a:g} m {s:.3f}" for a, s in spread.items())
        + ")"
    )
    rows = [
        (
            "most even controller across arenas",
            cell,
            study.FINDINGS["even"],
            _verdict(even == 45.0 if 45.0 in spread else None),
        )
    ]
    if 10.0 in spread:
        m = means.sel(controller_arena=10.0)
        own = float(m.sel(test_arena=10.0)) if 10.0 in cv.test_arena.values else None
        larger = [(float(t), float(m.sel(test_arena=t))) for t in cv.test_arena.values if t > 10.0]
        if own is not None and larger:
            cell = f"{own:.3f} in 10 m → " + ", ".join(f"{v:.3f} in {t:g} m" for t, v in larger)
            rows.append(
                (
                    "10 m controller in larger arenas",
                    cell,
                    study.FINDINGS["drop"],
                    _verdict(all(v < own for _, v in larger)),
                )
            )
    return rows


def scalability_rows(sc: xr.Dataset | None) -> list[tuple[str, str, str, str]]:
    if sc is None:
        return [("scalability", "not available (no scalability.h5)", study.FINDINGS["best_n"], "—")]
    sizes = [int(n) for n in sc.n_robots.values]
    mean, sd = sc.fitness.mean("repetition").values, sc.fitness.std("repetition", ddof=1).values
    best = [sizes[i] for i in np.argmax(mean, axis=1)]
    low = [sizes[i] for i in np.argmin(sd, axis=1)]
    ctrl = [float(a) for a in sc.controller_arena.values]
    cell_best = ", ".join(f"{a:g} m: N = {n}" for a, n in zip(ctrl, best, strict=True))
    cell_low = ", ".join(f"{a:g} m: N = {n}" for a, n in zip(ctrl, low, strict=True))
    return [
        (
            "N with the highest mean fitness (per controller)",
            cell_best,
            study.FINDINGS["best_n"],
            _verdict(all(n == 14 for n in best) if 14 in sizes else None),
        ),
        (
            "N with the lowest spread (sd)",
            cell_low,
            study.FINDINGS["spread_n"],
            _verdict(all(n == 50 for n in low) if 50 in sizes else None),
        ),
    ]


def behaviour_rows(beh: dict[float, xr.Dataset] | None) -> list[tuple[str, str, str, str]]:
    if not beh:
        return [
            (
                "collective behaviour",
                "not available (no behaviour.h5)",
                study.FINDINGS["peaks"],
                "—",
            )
        ]
    rising, n_peaks, start, rest, mean_coll = 0, 0, {}, {}, {}
    for arena, ds in beh.items():
        w = smoothing(ds)[0]
        for r in range(ds.sizes["repetition"]):
            order, f = ds.order.values[r], moving_average(ds.mean_field.values[r], w)
            slope = np.gradient(f)
            peaks = order_peaks(order, w)
            rising += int(np.sum(slope[peaks] > 0))
            n_peaks += len(peaks)
        c = ds.collisions.values.astype(float)
        k = max(1, int(round(START_FRACTION * c.shape[1])))
        start[arena], rest[arena] = c[:, :k].mean(), c[:, k:].mean() if c.shape[1] > k else np.nan
        mean_coll[arena] = c.mean()
    arenas = sorted(beh)
    most = max(mean_coll, key=mean_coll.get)
    return [
        (
            "order peaks at which f_t is rising",
            f"{rising} of {n_peaks} peaks ({100 * rising / n_peaks:.0f} %)"
            if n_peaks
            else f"no peak of order stands out (prominence < {PEAK_PROMINENCE:g}, or "
            f"{PEAK_RELATIVE:g} of the curve's range)",
            study.FINDINGS["peaks"],
            _verdict(rising > n_peaks / 2 if n_peaks else None),
        ),
        (
            f"collisions (pairs/period), first {START_FRACTION:.0%} vs rest",
            ", ".join(f"{a:g} m: {start[a]:.2f} vs {rest[a]:.2f}" for a in arenas),
            study.FINDINGS["start"],
            _verdict(all(start[a] > rest[a] for a in arenas)),
        ),
        (
            "arena with the most collisions",
            f"{most:g} m (" + ", ".join(f"{a:g} m {mean_coll[a]:.2f}" for a in arenas) + ")",
            study.FINDINGS["smallest"],
            _verdict(most == min(arenas)),
        ),
    ]


def comparison_table(
    evolution: xr.Dataset | None = None,
    crossval: xr.Dataset | None = None,
    scalability: xr.Dataset | None = None,
    behaviour: dict[float, xr.Dataset] | None = None,
) -> str:
    """Markdown: | quantity | this experiment | study (GECCO 2022) | agrees |."""
    rows = (
        evolution_rows(evolution)
        + flexibility_rows(crossval)
        + scalability_rows(scalability)
        + behaviour_rows(behaviour)
    )
    lines = [
        "| quantity | this experiment | study (GECCO 2022, docs/model.md §9) | agrees |",
        "|---|---|---|:-:|",
    ]
    lines += [f"| {q} | {mine} | {ref} | {ok} |" for q, mine, ref, ok in rows]
    return "\n".join(lines)


__all__ = ["comparison_table"]
