"""`taichi-swarm report RUNS_DIR`: every figure of the analysis as PNG and PDF, and
`report.md` with the comparison table (docs/model.md §9) and the re-test tables (§8),
in `RUNS_DIR/report/`.

A figure whose data is missing (no crossval.h5 yet, no behaviour.h5, ...) is skipped with a
one-line warning; only a missing or foreign RUNS_DIR is an error. The follow-ups' re-tests
(`taichi-swarm robustness`, `ratios`, `adaptive`) are drawn, and their tables given, whenever
their file (robustness.h5, ratios.h5, adaptive.h5) is in RUNS_DIR; without it, silently not.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from ..config import describe_task
from ..study import adaptive, fsio, interrupts, ratios, retests, robustness
from ..study.behaviour import format_behaviour, read_sources, read_summary
from ..study.rundir import (
    RETEST_AXIS,
    changed_sources,
    load_experiment,
    record_written,
    run_paths,
    run_sources,
    writer_lock,
)
from . import study_numbers
from .figures_behaviour import plot_collective_behaviour, plot_collisions, plot_trajectories
from .figures_evolution import final_best, plot_efficacy, plot_landscape
from .figures_followups import plot_adaptive
from .figures_map_elites import plot_archive, plot_qd_progress
from .figures_ratios import plot_ratios
from .figures_retests import plot_flexibility, plot_scalability
from .figures_robustness import plot_robustness
from .loaders import (
    MissingData,
    experiment_dir,
    load_adaptive,
    load_behaviour_all,
    load_crossval,
    load_evolution,
    load_map_elites,
    load_ratios,
    load_robustness,
    load_scalability,
)
from .replay import check_thinning, replay_data
from .report_html import page, provenance_markdown
from .style import figure_bytes, save_figure, stamp
from .tables import comparison_table

# name of the figure, its function, the data it needs (a key of `load_all`).
FIGURES: list[tuple[str, Callable, str]] = [
    ("landscape", plot_landscape, "experiment"),
    ("efficacy", plot_efficacy, "evolution"),
    ("flexibility", plot_flexibility, "crossval"),
    ("scalability", plot_scalability, "scalability"),
    ("collective_behaviour", plot_collective_behaviour, "behaviour"),
    ("collisions", plot_collisions, "behaviour"),
    ("trajectories", plot_trajectories, "behaviour"),
]
# drawn only for a MAP-Elites experiment (`figures_for`)
MAP_ELITES_FIGURES: list[tuple[str, Callable, str]] = [
    ("map_elites_progress", plot_qd_progress, "map_elites"),
    ("map_elites_archive", plot_archive, "map_elites"),
]
# drawn whenever the follow-up re-test's file is in the experiment directory
FOLLOWUP_FIGURES: list[tuple[str, Callable, str]] = [
    ("robustness", plot_robustness, "robustness"),
    ("ratios", plot_ratios, "ratios"),
    ("adaptive", plot_adaptive, "adaptive"),
]
LOADERS = {
    "evolution": load_evolution,
    "crossval": load_crossval,
    "scalability": load_scalability,
    "behaviour": load_behaviour_all,
    "robustness": load_robustness,
    "ratios": load_ratios,
    "adaptive": load_adaptive,
}
OPTIONAL = {key for _, _, key in FOLLOWUP_FIGURES}  # no file: not run, and no warning


def figures_for(exp) -> list[tuple[str, Callable, str]]:
    """The figures of an experiment: FIGURES, MAP_ELITES_FIGURES for a MAP-Elites one, and
    FOLLOWUP_FIGURES (each drawn only where its re-test's file is)."""
    maps = MAP_ELITES_FIGURES if exp.optimiser_name == "map_elites" else []
    return FIGURES + maps + FOLLOWUP_FIGURES


def load_all(runs_dir: Path, exp=None) -> tuple[dict, dict[str, str]]:
    """Every data set of an experiment that can be read, and why each other one cannot (a
    follow-up re-test that was not run is neither: it is left out)."""
    data, missing = {"experiment": runs_dir}, {}
    loaders = dict(LOADERS)
    if exp is not None and exp.optimiser_name == "map_elites":
        loaders["map_elites"] = load_map_elites
    skipped: dict[str, None] = {}
    for key, loader in loaders.items():
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                data[key] = loader(runs_dir)
        except MissingData as exc:
            if key not in OPTIONAL:
                missing[key] = str(exc)
        except ValueError as exc:
            missing[key] = str(exc)
        # the loaders' other lines are the figures' "skipped (...)"; these name a file left
        # out and why (a FIFO, a foreign run), which "incomplete: 1 of 4 runs" does not
        skipped.update((str(w.message), None) for w in caught
                       if str(w.message).endswith("; skipped"))  # fmt: skip
    for line in skipped:  # once each: several loaders read the same run files
        warnings.warn(line, stacklevel=3)
    return data, missing


def caption(func: Callable) -> str:
    """The first paragraph of a figure function's docstring, on one line."""
    doc = inspect.getdoc(func) or ""
    return " ".join(doc.split("\n\n")[0].split())


def write_report(
    runs_dir: str | Path,
    out: str | Path | None = None,
    formats: Iterable[str] = ("png", "pdf"),
    echo=print,
    html: bool = False,
    replay_every: int = 10,
    replay_repetitions: int = 1,
) -> Path:
    """Write the figures and report.md into out (default RUNS_DIR/report); returns out.
    With `html` also report.html, the same report as one self-contained page (figures inlined,
    the provenance of the data, and an in-page replay of behaviour.h5 thinned to every
    `replay_every`-th period of its first `replay_repetitions` recordings)."""
    runs_dir = experiment_dir(runs_dir)
    exp = load_experiment(runs_dir)
    formats = tuple(formats)
    for fmt in formats:
        if fmt not in ("png", "pdf", "svg"):
            raise ValueError(f"--formats: expected png, pdf or svg, got {fmt!r}")
    check_thinning(replay_every, replay_repetitions)
    out = Path(out) if out is not None else runs_dir / "report"
    replay = (replay_every, replay_repetitions) if html else None
    with writer_lock(runs_dir, "report", out):
        return _write_report(runs_dir, exp, out, formats, echo, replay)


def incomplete(evolution, exp) -> str | None:
    """ "incomplete: 3 of 10 generations" when some run of the experiment holds fewer than it
    plans, "incomplete: 1 of 4 runs missing or unreadable" (and what the others hold) when some
    run could not be read, "incomplete: ..." when a run is not marked complete; None for a
    finished experiment."""
    planned, total = exp.generations, len(exp.arenas) * exp.runs
    read = np.zeros(0, dtype=int)  # the generations of each run that was read
    status = np.zeros(0, dtype=str)
    if evolution is not None:
        status = evolution.status.values.ravel()
        held = (~np.isnan(evolution.best_fitness.values)).sum(axis=-1).ravel()
        read, status = held[status != "missing"], status[status != "missing"]
    missing = total - len(read)
    fewest = int(read.min()) if len(read) else 0
    if missing:
        runs = f"{missing} of {total} run{'s' if total > 1 else ''} missing or unreadable"
        if not len(read):
            return f"incomplete: {runs}"
        others = "the other holds" if len(read) == 1 else "the others hold"
        held = f"all {planned}" if fewest >= planned else f"{fewest} of {planned}"
        return f"incomplete: {runs}; {others} {held} generations"
    if fewest < planned:
        return f"incomplete: {fewest} of {planned} generations"
    unfinished = int((status != "complete").sum())
    if unfinished:
        return f"incomplete: {unfinished} run{'s' if unfinished > 1 else ''} not marked complete"
    return None


def stale(runs_dir: Path, data: dict, exp=None) -> list[str]:
    """One line per re-test whose run files changed since it was computed."""
    lines = []
    for kind in ("crossval", "scalability"):
        if kind in data:
            lines += changed_sources(runs_dir, data[kind].attrs.get("sources"), f"{kind}.h5")
    if "behaviour" in data:
        path = next(iter(data["behaviour"].values())).attrs["path"]
        lines += changed_sources(runs_dir, read_sources(path), "behaviour.h5")
    for kind in ("robustness", "ratios"):
        if kind in data:
            lines += changed_sources(runs_dir, data[kind]["sources"], f"{kind}.h5")
    if "adaptive" in data:  # its own runs; the baseline experiment's are elsewhere
        own = run_sources(runs_dir, exp or load_experiment(runs_dir))
        stored = {k: v for k, v in data["adaptive"]["sources"].items() if k in own}
        lines += changed_sources(runs_dir, stored, "adaptive.h5")
    return lines


def _write_report(runs_dir: Path, exp, out: Path, formats: tuple[str, ...], echo,
                  replay: tuple[int, int] | None = None) -> Path:  # fmt: skip
    figures = figures_for(exp)
    data, missing = load_all(runs_dir, exp)
    # the manifest names what may be written, before it is: the figures whose data is here
    names = [f"{name}.{fmt}" for name, _, key in figures if key in data for fmt in formats]
    pages = ("report.md", "report.html") if replay else ("report.md",)
    record_written(runs_dir, *(out / n for n in (*names, *pages)))
    fsio.make_dirs(out)
    note = incomplete(data.get("evolution"), exp)
    if note:
        warnings.warn(f"report: {runs_dir} is {note}; every figure and report.md say so",
                      stacklevel=3)  # fmt: skip
    notes = stale(runs_dir, data, exp)
    for line in notes:
        warnings.warn(f"report: {line}", stacklevel=3)
    written, pngs = [], {}
    for name, func, key in figures:
        interrupts.check()
        if key not in data and key not in missing:  # a follow-up re-test that was not run
            continue
        if key in missing:
            warnings.warn(f"report: {name} figure skipped ({missing[key]})", stacklevel=2)
            continue
        try:
            fig = func(data[key])
        except ValueError as exc:
            warnings.warn(f"report: {name} figure skipped ({exc})", stacklevel=2)
            continue
        if note:
            stamp(fig, note)
        paths = save_figure(fig, out / name, formats)
        written.append((name, func, paths))
        if replay:  # the page inlines a PNG of every figure, whatever the formats
            png = out / f"{name}.png"
            pngs[png.name] = png.read_bytes() if "png" in formats else figure_bytes(fig)
        echo(f"figure: {', '.join(str(p) for p in paths)}")
    # what wrote the data: read once from every data file, for report.md and the page
    prov = provenance_markdown(runs_dir, existing_run_files(runs_dir, exp))
    md = report_markdown(runs_dir, exp, data, missing, written, formats, note, notes,
                         provenance=prov)  # fmt: skip
    fsio.write_atomic(out / "report.md", md)
    echo(f"written: {out / 'report.md'}")
    if replay:
        _write_page(runs_dir, exp, out, data, missing, written, note, notes, pngs, replay,
                    prov)  # fmt: skip
        echo(f"written: {out / 'report.html'}")
    return out


def _write_page(runs_dir, exp, out, data, missing, written, note, notes, pngs, replay,
                prov) -> None:  # fmt: skip
    """report.html: the report's Markdown with the PNGs inlined and no links to the other
    formats' files (the page travels alone), and the replay of behaviour.h5 when there is one."""
    interrupts.check()
    shown = [(name, func, [paths[0].with_suffix(".png")]) for name, func, paths in written]
    md = report_markdown(runs_dir, exp, data, missing, shown, ("png",), note, notes, links=False,
                         provenance=prov)  # fmt: skip
    payload = None
    if "behaviour" in data:
        path = next(iter(data["behaviour"].values())).attrs["path"]
        payload = replay_data(path, None, *replay)
    text = page(f"Report: experiment {exp.name}", md, pngs, payload, exp.to_json())
    fsio.write_atomic(out / "report.html", text.encode("utf-8"))


def md_block(text: str) -> str:
    """Captions, tables and notes as the CLI prints them, as Markdown: each table with the
    line printed before it as its caption (a paragraph above it), the lines printed after a
    table as a list of notes below it, and blank lines between; no empty line becomes a
    bullet, and no caption comes after its table."""
    runs: list[tuple[bool, list[str]]] = []  # (is a table, its lines), blank lines dropped
    for line in text.splitlines():
        if not line.strip():
            runs.append((False, []))
            continue
        table = line.startswith("|")
        if runs and runs[-1][0] == table and runs[-1][1]:
            runs[-1][1].append(line)
        else:
            runs.append((table, [line]))
    runs = [r for r in runs if r[1]]
    parts: list[str] = []
    after_table = False
    for k, (table, lines) in enumerate(runs):
        if table:
            parts.append("\n".join(lines))
            after_table = True
            continue
        caption = k + 1 < len(runs) and runs[k + 1][0]
        notes, head = (lines[:-1], lines[-1:]) if caption else (lines, [])
        if notes:
            parts.append("\n".join(f"- {n}" for n in notes) if after_table else " ".join(notes))
        if head:
            parts.append(head[0])
        after_table = after_table and not head
    return "\n\n".join(parts)


def report_markdown(
    runs_dir: Path, exp, data: dict, missing: dict, written: list, formats: tuple[str, ...],
    note: str | None = None, notes: list[str] = (), links: bool = True,
    provenance: str | None = None,
) -> str:  # fmt: skip
    """report.md's text; `provenance`: its table as `provenance_markdown` gives it (read from
    the data files when None)."""
    cfg = exp.sim_config(exp.arenas[0])
    lines = [f"# Report: experiment `{exp.name}`", ""]
    if note:
        lines += [f"**{note[0].upper()}{note[1:]}.** The evolution is not finished: every figure "
                  "and table below shows only what its runs hold so far.", ""]  # fmt: skip
    if notes:
        lines += [*(f"- **stale:** {line}" for line in notes), ""]
    optimiser = {"de": "DE", "cmaes": "CMA-ES", "map_elites": "MAP-Elites"}.get(
        exp.optimiser_name, f"`{exp.optimiser_name}`"
    )  # a plug-in: its "module:Class"
    lines += [
        f"Arenas {', '.join(f'{a:g} m' for a in exp.arenas)}; {exp.runs} runs per arena; "
        f"{exp.generations} generations of {exp.population} candidates ({optimiser}), each the "
        f"{exp.aggregate} over {exp.repetitions} spawns of {cfg.duration:g} s with N = "
        f"{cfg.n_robots} robots; seed {exp.seed}. Data: `{runs_dir}`.",
        "",
        f"Controller `{cfg.controller}`; fitness (the task, mean over the periods of "
        f"f_k): `{describe_task(cfg.task)}`.",
        "",
    ]
    if (exp.optimiser_name == "de" and cfg.n_robots == 14 and cfg.groups is None
            and not cfg.task):  # fmt: skip
        lines += [
            "## This experiment and the study",
            "",
            "This experiment's numbers beside the study's. The study's (docs/model.md §9) are "
            f"for {study_numbers.budget()} evaluations; a smaller experiment is not expected "
            "to reach them.",
            "",
            comparison_table(
                data.get("evolution"),
                data.get("crossval"),
                data.get("scalability"),
                data.get("behaviour"),
            ),
            "",
        ]
    else:  # another optimiser or swarm: the study's numbers answer another question
        lines += ["This is not the study's problem (its DE on homogeneous swarms of 14 robots), "
                  "so the report does not compare it with the study's numbers (docs/model.md §9).",
                  ""]  # fmt: skip
    if "evolution" in data:
        lines += [
            "## Evolution",
            "",
            "Final best-so-far fitness of the runs, per arena.",
            "",
            "| arena | runs | final best fitness (mean ± sd) |",
            "|---:|---:|---:|",
        ]
        for arena, f in final_best(data["evolution"]).items():
            sd = f.std(ddof=1) if len(f) > 1 else 0.0
            lines.append(f"| {arena:g} m | {len(f)} | {f.mean():.3f} ± {sd:.3f} |")
        lines.append("")
    for kind in ("crossval", "scalability"):
        if kind in data:
            ds, axis = data[kind], RETEST_AXIS[kind]
            table = {"fitness": ds.fitness.values, "controller_arena": ds.controller_arena.values,
                     axis: ds[axis].values}  # fmt: skip
            lines += [
                f"## {'Flexibility' if kind == 'crossval' else 'Scalability'}",
                "",
                md_block(retests.format_table(kind, table, ds.attrs["statistics"])),
                "",
            ]
    if "behaviour" in data:
        path = next(iter(data["behaviour"].values())).attrs["path"]
        lines += [
            "## Collective behaviour",
            "",
            md_block(format_behaviour(read_summary(path))),
            "",
        ]
    followups = {
        "robustness": ("Robustness", lambda r: robustness.format_table(r, r["statistics"])),
        "ratios": ("Group mix and spawn distance", ratios.format_table),
        "adaptive": ("Adaptive controller", lambda r: adaptive.format_table(r, r["statistics"])),
    }
    for kind, (title, table) in followups.items():
        if kind in data:
            lines += [f"## {title}", "", md_block(table(data[kind])), ""]
    lines += ["## Figures", ""]
    for name, func, paths in written:
        shown = next((p for p in paths if p.suffix in (".png", ".svg")), paths[0])
        others = ", ".join(f"[{p.suffix[1:].upper()}]({p.name})" for p in paths)
        lines += [
            f"### {name.replace('_', ' ')}",
            "",
            f"![{name}]({shown.name})",
            "",
            f"{caption(func)} ({others})" if links else caption(func),
            "",
        ]
    lines += [f"- not drawn ({key}): {why}" for key, why in missing.items()]
    lines += ["", "## Provenance", "", "What wrote each data file the report read.", "",
              provenance if provenance is not None
              else provenance_markdown(runs_dir, existing_run_files(runs_dir, exp))]  # fmt: skip
    return "\n".join(lines).rstrip() + "\n"


def existing_run_files(runs_dir: Path, exp) -> list[Path]:
    """The experiment's run files that are on disk, arena by arena."""
    return [p for arena in exp.arenas for p in run_paths(runs_dir, exp, arena) if p.is_file()]


__all__ = ["write_report", "FIGURES", "MAP_ELITES_FIGURES", "FOLLOWUP_FIGURES", "figures_for",
           "load_all", "md_block", "report_markdown"]  # fmt: skip
