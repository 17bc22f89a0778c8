"""Figure of the robustness re-test (`study/robustness.py`): each best controller's fitness
against each perturbation alone (sensor-noise level, failed fraction, field switch), the other
two at their first, clean, value; one line per controller, mean ± sd over held-out spawns, and
the Mann-Whitney mark of each condition against clean that the re-test's table gives."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ..study.robustness import single_perturbations, statistics
from ..study.stats import significance_mark
from .sources import followup_source
from .style import legend, new_figure, styled

LINESTYLES = {"ours": "-", "study": "--"}
MARKS_NOTE = ("Mann–Whitney U vs clean: *\u00a0p<0.05, **\u00a0p<0.01, "
              "***\u00a0p<0.001")  # fmt: skip


def _colour(arena: float, arenas: list[float]) -> str:
    palette = ("#1b6ca8", "#d1495b", "#3a9d5d", "#edae49", "#66462c", "#7b5ea7")
    return palette[arenas.index(arena) % len(palette)]


@styled
def plot_robustness(source) -> Figure:
    """Robustness: fitness (0-1, mean ± sd over the held-out spawns) of each best controller
    (one line each; dashed: the study's own) under each perturbation alone, the other two at
    their first, clean, value: sensor-noise level (multiples of the real Thymios' noise), the
    fraction of robots that fail, and the field the landscape switches to. A condition whose
    fitness differs from clean is marked as the re-test's table marks it (Mann-Whitney U:
    * p < 0.05, ** p < 0.01, *** p < 0.001; no mark: not significant).

    `source`: an experiment directory or robustness.h5 (`load_robustness`), or the re-test in
    memory: the dict of `study.robustness.read`, of `study.robustness.robustness` or of
    `combine` (fitness (controller, noise, failure, switch, repetition) with controller, arena,
    noise, failure and switch; `sources.followup_source`).
    """
    result = followup_source(source, "robustness")
    fit = np.asarray(result["fitness"])  # (controller, noise, failure, switch, repetition)
    rows = single_perturbations(result, result.get("statistics") or statistics(result))
    arenas = sorted({float(a) for a in result["arena"]})
    panels = [
        ("noise", "sensor noise level (x the real Thymios')", lambda c: fit[c, :, 0, 0]),
        ("failure", f"failed fraction ({result.get('retest', {}).get('failure_mode', 'stop')})",
         lambda c: fit[c, 0, :, 0]),
        ("switch", "field after the switch", lambda c: fit[c, 0, 0, :]),
    ]  # fmt: skip
    panels = [p for p in panels if len(result[p[0]]) > 1]
    if not panels:
        raise ValueError("robustness: every axis has a single value; nothing to draw")
    kinds = [(float(a), str(c).split()[0]) for a, c in zip(result["arena"], result["controller"],
                                                            strict=True)]  # fmt: skip
    by_arena = len(set(kinds)) == len(kinds)  # one "ours" and one "study" line per arena at most
    fig = new_figure(2.6 * len(panels) + 1.0, 3.2)
    axes = fig.subplots(1, len(panels), sharey=True, squeeze=False)[0]
    for ax, (axis, xlabel, cells) in zip(axes, panels, strict=True):
        values = result[axis]
        x = np.arange(len(values)) if axis == "switch" else np.asarray(values, float)
        for c, label in enumerate(result["controller"]):
            data = cells(c)
            kind = str(label).split()[0]
            colour = (_colour(float(result["arena"][c]), arenas) if by_arena
                      else _colour(c, list(range(len(kinds)))))  # fmt: skip
            mean = data.mean(axis=-1)
            sd = data.std(axis=-1, ddof=1) if data.shape[-1] > 1 else np.zeros_like(mean)
            ax.errorbar(x, mean, yerr=sd, capsize=2, marker="o", ms=3, lw=1.2,
                        ls=LINESTYLES.get(kind, "-"), color=colour, label=str(label))  # fmt: skip
            for i, row in enumerate(rows[str(label)][axis]):
                mark = significance_mark(row.get("p_value"))
                if i and mark != "ns":
                    ax.annotate(mark, (x[i], mean[i] + sd[i]), xytext=(0, 1.5),
                                textcoords="offset points", ha="center", va="bottom",
                                fontsize=7.5, color=colour)  # fmt: skip
        if axis == "switch":
            ax.set_xticks(x, [str(v) for v in values])
            ax.set_xlim(-0.5, len(values) - 0.5)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.25, lw=0.5)
    axes[0].set_ylabel("fitness (mean ± sd)")
    axes[0].margins(y=0.12)  # room above the error bars for the marks
    handles, labels = axes[0].get_legend_handles_labels()
    legend(fig, handles, labels, loc="outside lower center", ncol=len(labels), fontsize=7,
           title=MARKS_NOTE, title_fontsize=7)  # fmt: skip
    reps = fit.shape[-1]
    fig.suptitle(f"Robustness: each perturbation alone, on held-out spawns ({reps} each)")
    return fig


def combine(results: dict[str, dict]) -> dict:
    """Several robustness results on the same grid as one, each controller relabelled
    "<key>: <label>" (e.g. the controllers evolved with and without noise, for one figure)."""
    first = next(iter(results.values()))
    for key, r in results.items():
        for axis in ("noise", "failure", "switch"):
            if list(r[axis]) != list(first[axis]):
                raise ValueError(f"{key}: its {axis} axis differs from the first result's")
    return {
        "fitness": np.concatenate([r["fitness"] for r in results.values()]),
        "controller": np.array([f"{k}: {c}" for k, r in results.items() for c in r["controller"]]),
        "arena": np.concatenate([r["arena"] for r in results.values()]),
        **{axis: first[axis] for axis in ("noise", "failure", "switch")},
        "retest": first.get("retest", {}),
    }


def transfer_rows(a: dict, b: dict, label_a: str, label_b: str) -> list[dict]:
    """Per condition of two single-controller robustness results on the same spawns: each
    mean and the Mann-Whitney U test between them (does b's controller transfer better?)."""
    from ..study.stats import mann_whitney

    rows = []
    fa, fb = np.asarray(a["fitness"])[0], np.asarray(b["fitness"])[0]
    for n, lv in enumerate(a["noise"]):
        for f, fr in enumerate(a["failure"]):
            for s, sw in enumerate(a["switch"]):
                t = mann_whitney(fb[n, f, s], fa[n, f, s])
                rows.append({"noise": float(lv), "failure": float(fr), "switch": str(sw),
                             label_a: float(fa[n, f, s].mean()),
                             label_b: float(fb[n, f, s].mean()), **t})  # fmt: skip
    return rows
