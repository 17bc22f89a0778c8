"""The hostile group of the stress script: the cases of issue 20 as regressions, each on a
fresh copy of the finished tiny experiment, each command with a timeout (a timeout is a hang).

- something else in place of a file: a FIFO, /dev/zero (a symlink) or a directory in place of
  a run file, for summary, report, robustness and `evolve --resume`; a FIFO in place of
  experiment.json; /dev/zero or a directory as --config (evolve, summary, report, robustness,
  calibrate) or as calibrate's STUDY_H5. Due: a line naming the file at once (a warning that
  skips the run, exit 0; or one `error:` line, exit 2), the other files untouched.
- limits: `--duration 1e12` (evolve, also on local:2; robustness) and a MAP-Elites archive of
  1000 x 1000 x 1000 cells (evolve, also on local:2): one line naming the field, before
  anything is written.
- a foreign run file symlinked in (run 1 of an experiment of 10 generations, or this one's run
  0 as run 1): summary, report and robustness skip it with a line; `--resume` refuses it.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
from pathlib import Path

from stress_common import (
    ROOT,
    Tally,
    added,
    changed,
    cli,
    cli_argv,
    evolve_argv,
    judge_refusal,
    lock_state,
    new_tag,
    orphans,
    snapshot,
)  # fmt: skip

from taichi_swarm.study.rundir import MANIFEST_KEY

STUDY = ROOT / "tests" / "fixtures" / "study_slice.h5"
ROBUSTNESS = ("--repetitions", "2", "--noise-levels", "0", "--failure-fractions", "0",
              "--switches", "none", "--duration", "2")  # fmt: skip
# What each command writes itself: not a loss when it changes
OUTPUTS = {"summary": ("summary.json",), "report": ("report",),
           "robustness": ("robustness.h5",), "evolve": ()}  # fmt: skip


def commands(exp: Path) -> dict[str, list[str]]:
    return {
        "summary": cli_argv("summary", str(exp)),
        "report": cli_argv("report", str(exp), "--formats", "png"),
        "robustness": cli_argv("robustness", str(exp), *ROBUSTNESS),
        "evolve": evolve_argv(exp, "--resume"),
    }


def judge(t: Tally, case: str, argv: list[str], root: Path, command: str, *,
          refusal: str | None = None, warning: str | None = None, timeout: float = 90,
          absent: Path | None = None) -> None:  # fmt: skip
    """Run `argv` on the experiment at `root`: due is a refusal matching `refusal` (nothing
    there changed or added), or where `warning` is given exit 0 with a warning matching it
    (nothing but the command's own outputs changed); `absent` must not exist after."""
    tag = new_tag("hostile")
    before, settings = snapshot(root), experiment(root)
    ran = cli(argv=argv, timeout=timeout, tag=tag)
    after = snapshot(root)
    left = orphans(tag, grace=5)
    mine = OUTPUTS.get(command, ())
    if warning is not None and ran.rc == 0 and not ran.hung and not ran.traceback():
        # a command records its outputs in experiment.json's manifest: that alone may change
        lost = changed(snapshot_less(before, (*mine, "experiment.json")),
                       snapshot_less(after, (*mine, "experiment.json")))  # fmt: skip
        now = experiment(root)
        if settings is not None and (now is None or now[0] != settings[0]
                                     or not set(settings[1]) <= set(now[1])):  # fmt: skip
            lost.append("experiment.json (beyond its manifest)")
        said = [w for w in ran.warnings() if re.search(warning, w)]
        if lost:
            outcome, detail = "loss", f"changed or gone: {', '.join(lost[:4])}"
        elif not said:
            outcome, detail = "other", f"exit 0 without a line ~ {warning!r}: {ran.warnings()}"
        elif ran.said():
            outcome, detail = "other", f"more lines: {ran.said()[:2]}"
        else:
            outcome, detail = "ok", said[0][:160]
    else:
        outcome, detail = judge_refusal(ran, refusal or warning, changed(before, after),
                                        added(before, after))  # fmt: skip
        if outcome == "refusal" and refusal is None and warning is None:
            outcome, detail = "other", f"refused: {detail}"
    if outcome in ("ok", "refusal"):
        if left:
            outcome, detail = "orphan", left[0]
        elif lock_state(root) != "none" and root.is_dir():
            outcome, detail = "other", f"experiment.lock {lock_state(root)} after it"
        elif absent is not None and absent.exists():
            outcome, detail = "other", f"{absent} was made"
    t.add(case, outcome, detail)


def experiment(root: Path) -> tuple[dict, list] | None:
    """experiment.json without its manifest, and the manifest (None if unreadable)."""
    path = root / "experiment.json"
    if not path.is_file():  # a FIFO there would block this read
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return {k: v for k, v in data.items() if k != MANIFEST_KEY}, data.get(MANIFEST_KEY, [])


def snapshot_less(snap: dict[str, str], skip: tuple[str, ...]) -> dict[str, str]:
    return {k: v for k, v in snap.items()
            if not any(k == s or k.startswith(s + "/") for s in skip)}  # fmt: skip


_n = itertools.count()


def copy(ref: Path, work: Path, t: Tally) -> Path:
    out = work / f"h{next(_n)}"
    shutil.copytree(ref, out, symlinks=True)
    return out


def in_place(repeats: int, ref: Path, work: Path) -> Tally:
    t = Tally("hostile: not a file")
    for _ in range(repeats):
        for kind, make, named in (
            ("a FIFO", os.mkfifo, r"not a regular file \(a FIFO\)"),
            ("/dev/zero", lambda p: p.symlink_to("/dev/zero"),
             r"not a regular file \(a character device\)"),
            ("a directory", lambda p: p.mkdir(), r"not a regular file \(a directory\)|is a "
             r"directory"),
        ):  # fmt: skip
            for command in ("summary", "report", "robustness", "evolve"):
                exp = copy(ref, work, t)
                run = exp / "arena30" / "run1.h5"
                run.unlink()
                make(run)
                pattern = rf"arena30/run1\.h5.*(?:{named})"
                judge(t, f"{kind} as a run file: {command}", commands(exp)[command], exp,
                      command, refusal=pattern, warning=pattern)  # fmt: skip
        for command in ("summary", "evolve"):
            exp = copy(ref, work, t)
            (exp / "experiment.json").unlink()
            os.mkfifo(exp / "experiment.json")
            judge(
                t,
                f"a FIFO as experiment.json: {command}",
                commands(exp)[command],
                exp,
                command,
                refusal=r"experiment\.json.*not a regular file \(a FIFO\)",
            )
        for kind, config in (("/dev/zero", Path("/dev/zero")), ("a directory", work)):
            named = rf"{re.escape(str(config))}.*(?:not a regular file|directory)"
            exp = copy(ref, work, t)
            new = work / f"new{next(_n)}"
            for command, argv in (
                ("evolve", cli_argv("evolve", "--config", str(config), "--out", str(new),
                                    "--quiet")),
                ("summary", cli_argv("summary", str(exp), "--config", str(config))),
                ("report", cli_argv("report", str(exp), "--config", str(config))),
                ("robustness", cli_argv("robustness", str(exp), "--config", str(config),
                                        *ROBUSTNESS)),
                ("calibrate", cli_argv("calibrate", str(STUDY), "--config", str(config),
                                       "--out", str(new), "--quiet")),
            ):  # fmt: skip
                judge(t, f"{kind} as --config: {command}", argv, exp, command, refusal=named,
                      absent=new)  # fmt: skip
        fifo = work / f"study-fifo{next(_n)}"
        os.mkfifo(fifo)
        for kind, study in (("/dev/zero", Path("/dev/zero")), ("a directory", work),
                            ("a FIFO", fifo)):  # fmt: skip
            new = work / f"new{next(_n)}"
            judge(t, f"{kind} as STUDY_H5: calibrate", cli_argv(
                "calibrate", str(study), "--out", str(new), "--quiet"), work / "none",
                "calibrate", refusal=rf"^error: STUDY_H5: .*{re.escape(str(study))}",
                absent=new)  # fmt: skip
    return t


def limits(repeats: int, ref: Path, work: Path) -> Tally:
    t = Tally("hostile: limits")
    big = work / "cells.toml"
    big.write_text('[optimiser]\nname = "map_elites"\ncells = [1000, 1000, 1000]\n')
    for _ in range(repeats):
        for where in ((), ("--cluster", "local:2")):
            on = " on local:2" if where else ""
            new = work / f"new{next(_n)}"
            judge(t, f"--duration 1e12{on}", evolve_argv(new, "--duration", "1e12", *where),
                  work / "none", "evolve", refusal=r"^error: sim\.duration: expected seconds "
                  r"> 0 and at most 86400", absent=new)  # fmt: skip
            new = work / f"new{next(_n)}"
            judge(t, f"MAP-Elites cells = [1000, 1000, 1000]{on}", cli_argv(
                "evolve", "--config", str(big), "--out", str(new), "--quiet", *where),
                work / "none", "evolve", refusal=r"^error: optimiser\.cells: .* MAP-Elites "
                "archives .* GiB", absent=new)  # fmt: skip
        exp = copy(ref, work, t)
        judge(t, "robustness --duration 1e12", cli_argv(
            "robustness", str(exp), *ROBUSTNESS[:-1], "1e12"), exp, "robustness",
            refusal=r"duration.*86400")  # fmt: skip
    return t


def foreign_runs(repeats: int, ref: Path, foreign: Path, work: Path) -> Tally:
    t = Tally("hostile: foreign run file")
    for _ in range(repeats):
        for kind, target, why in (
            ("run 1 of an experiment of 10 generations", foreign / "arena10" / "run1.h5",
             r"it holds 10 generations, the experiment plans 8"),
            ("this experiment's run 0 as run 1", None, r"it is run 0"),
        ):  # fmt: skip
            for command in ("summary", "report", "robustness", "evolve"):
                exp = copy(ref, work, t)
                run = exp / "arena10" / "run1.h5"
                run.unlink()
                run.symlink_to(target or exp / "arena10" / "run0.h5")
                pattern = rf"arena10/run1\.h5: not run 1 of this experiment \(.*{why}"
                if command == "evolve":
                    # run 1 of a longer run of these settings is this run 1, longer
                    judge(
                        t,
                        f"{kind} symlinked in: --resume",
                        commands(exp)[command],
                        exp,
                        command,
                        refusal=r"arena10/run1\.h5|already holds 10 generations",
                    )
                else:
                    judge(t, f"{kind} symlinked in: {command}", commands(exp)[command], exp,
                          command, warning=pattern)  # fmt: skip
    return t


def run(args, ref: Path, work: Path) -> list[Tally]:
    work = work / "hostile"
    work.mkdir()
    foreign = work / "foreign"
    ran = cli(argv=evolve_argv(foreign, generations=10), timeout=300)
    assert ran.rc == 0, ran.err[-2000:]
    return [in_place(args.hostile_repeats, ref, work), limits(args.hostile_repeats, ref, work),
            foreign_runs(args.hostile_repeats, ref, foreign, work)]  # fmt: skip
