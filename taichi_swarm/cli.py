"""`taichi-swarm` command line (docs/api.md): one sub-command per experiment step.

Bad input exits with status 2 and a one-line `error: ...` (no traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import signal
import sys
import time
import warnings
from pathlib import Path

from . import _startup, backend
from .bench.controllers import CONTROLLERS as CONTROLLER_ROWS
from .bench.models import GROWTH_FULL, GROWTH_LARGE, GROWTH_MODELS
from .config import SPAWN_BOX_RULES, STUDY_DURATION, FieldError
from .study import interrupts


def _add_cluster(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("cluster", "run the work units on Dask workers (docs/cluster.md; "
                             "pip install taichi-swarm[dask]); or a [cluster] table")  # fmt: skip
    g.add_argument("--cluster", metavar="local:N", help="a local cluster of N worker "
                   "processes, one thread each")  # fmt: skip
    g.add_argument("--scheduler", metavar="ADDRESS", help="a running Dask scheduler, e.g. "
                   "tcp://host:8786 (SSH, Slurm)")  # fmt: skip


def _cluster_spec(args: argparse.Namespace, toml: str | None):
    """Where the command's work units run: --cluster / --scheduler over the [cluster] table of
    the TOML file; None: here, in this process."""
    table = None
    if toml:
        from .config import load_toml

        table = load_toml(toml).get("cluster")
    if table is None and args.cluster is None and args.scheduler is None:
        return None
    from .study.cluster import ClusterSpec

    return ClusterSpec.parse(args.cluster, args.scheduler, table, args.cpu_threads,
                             where=f"{toml} [cluster]")  # fmt: skip


def _add_arch(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--arch", default=None, choices=backend.ARCHES,
        help="Taichi backend (default: the config's, else cpu); a GPU never falls back silently",
    )  # fmt: skip
    p.add_argument("--cpu-threads", type=int, default=None, help="cap on CPU threads")
    p.add_argument("--fast-math", choices=("on", "off"), default=None,
                   help="Taichi's fast-math (default: the config's fast_math, else off: "
                   "results the same on every CPU); a run made with it on resumes only with "
                   "it on")  # fmt: skip


def _fast_math(args: argparse.Namespace, exp=None) -> bool:
    """--fast-math over the experiment's fast_math (default off)."""
    if getattr(args, "fast_math", None) is not None:
        return args.fast_math == "on"
    return bool(exp.fast_math) if exp is not None else False


def _init(args: argparse.Namespace, exp=None) -> dict:
    """Taichi for a command: --arch, --cpu-threads and --fast-math over the experiment's
    settings (the defaults without one); returns the backend that runs."""
    arch = args.arch or (exp.arch if exp is not None else "cpu")
    return backend.init(arch, cpu_threads=args.cpu_threads, fast_math=_fast_math(args, exp))


BENCH_SUITES = ("main", "growth", "memory", "agreement", "fastmath", "controllers", "versus",
                "width", "peers", "all")  # fmt: skip


def _swarm_size(text: str) -> tuple[int, int]:
    """SxN ("100x14") -> (100, 14), for --peers-sizes."""
    try:
        S, N = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected SxN such as 100x14, got {text!r}") from None
    if S < 1 or N < 1:
        raise argparse.ArgumentTypeError(f"expected S, N >= 1, got {text!r}")
    return S, N


def _versus_mode(args: argparse.Namespace) -> str:
    """How --suite versus and width timed the two sides, for the JSON."""
    return "side by side, one core each" if args.versus_side_by_side else "alternating"


def cmd_bench(args: argparse.Namespace) -> int:
    import dataclasses
    import json

    least = {"swarms": 1, "robots": 1, "growth_swarms": 1, "growth_robots": 1,
             "growth_at_swarms": 1, "memory_swarms": 2, "fastmath_rounds": 1,
             "fastmath_swarms": 1, "versus_rounds": 1}  # fmt: skip
    for name, low in least.items():
        value = getattr(args, name)
        if value is not None and min(value if isinstance(value, list) else [value]) < low:
            raise ValueError(f"--{name.replace('_', '-')}: expected integers >= {low}")
    for name in ("duration", "ref_duration", "growth_work", "memory_duration"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')}: expected a positive number")
    sizes = {}  # the growth suite's SxN lists
    for name in ("growth_large", "growth_full"):
        try:
            sizes[name] = [_swarm_size(x) for x in getattr(args, name)]
        except argparse.ArgumentTypeError as e:
            raise ValueError(f"--{name.replace('_', '-')}: {e}") from None
    from .bench.speed import (
        DEFAULT_CASES,
        environment,
        format_environment,
        noise_cost,
        run_bench,
    )  # fmt: skip

    suites = set(args.suite)
    if "all" in suites:
        suites = set(BENCH_SUITES) - {"all", "width"}  # width: twice versus's work, asked alone
    if args.versus_side_by_side and suites & {"versus", "width"}:
        from .bench.versus import two_cpus

        two_cpus()  # refused before any suite runs
    arch = args.arch or "cpu"
    _init(args)
    env = environment()
    print(format_environment(env), flush=True)
    ref_duration = None if args.no_reference else args.ref_duration
    payload: dict = {"environment": env, "backend": env["backend"], "commit": env["commit"],
                     "machine": env["machine"]}  # fmt: skip
    if "main" in suites:
        cases = DEFAULT_CASES
        if args.swarms or args.robots:
            cases = [(s, n) for s in (args.swarms or [500]) for n in (args.robots or [14])]
        presets = {}
        for path in args.preset or []:
            from .study.experiment import ExperimentConfig

            exp = ExperimentConfig.from_toml(path)
            presets[exp.name] = {k: v for k, v in exp.sim.items() if k != "duration"}
        rows = run_bench(cases, duration=args.duration, ref_duration=ref_duration,
                         presets=presets)  # fmt: skip
        for name in presets:
            kin, pre = [r for r in rows if r.model in ("kinematic", name)][-2:]
            print(
                f"{name}'s model at S = {pre.n_swarms}: {pre.taichi_evals_per_s:.1f} evals/s, "
                f"{pre.taichi_evals_per_s / kin.taichi_evals_per_s:.0%} of the kinematic "
                f"model's {kin.taichi_evals_per_s:.1f} (timed back to back)"
            )
            pair = noise_cost(rows, name)
            if pair:
                plain, noisy = pair
                print(f"{name}'s model with sensor noise: {noisy.taichi_evals_per_s:.1f} evals/s, "
                      f"{noisy.taichi_evals_per_s / plain.taichi_evals_per_s:.0%} of the "
                      f"noiseless {plain.taichi_evals_per_s:.1f} (target: >= 85 %)")  # fmt: skip
        payload.update(duration_seconds=args.duration, ref_duration_seconds=ref_duration,
                       rows=[dataclasses.asdict(r) for r in rows])  # fmt: skip
    if "growth" in suites:
        from .bench.growth import run_growth

        rows = run_growth(args.growth_swarms, args.growth_robots, args.growth_at_swarms,
                          work=args.growth_work, reference=not args.no_reference,
                          models=args.growth_models, large=sizes["growth_large"],
                          full=sizes["growth_full"])  # fmt: skip
        payload["growth"] = [dataclasses.asdict(r) for r in rows]
    if "memory" in suites:
        from .bench.memory import run_memory

        rows = run_memory(arch, args.cpu_threads, n_swarms=args.memory_swarms,
                          duration=args.memory_duration)  # fmt: skip
        payload["memory"] = [dataclasses.asdict(r) | {"peak_above_init": r.peak_above_init}
                             for r in rows]  # fmt: skip
    if "fastmath" in suites:
        if arch != "cpu":
            print("fastmath: skipped (it times the CPU backend)")
        else:
            from .bench.fastmath import run_fastmath

            model = ("kinematic", {})
            if args.preset:
                from .study.experiment import ExperimentConfig

                exp = ExperimentConfig.from_toml(args.preset[0])
                model = (exp.name, {k: v for k, v in exp.sim.items() if k != "duration"})
            res = run_fastmath(args.fastmath_rounds, args.fastmath_swarms, model=model,
                               cpu_threads=args.cpu_threads, duration=args.duration)  # fmt: skip
            payload["fastmath"] = dataclasses.asdict(res) | {
                "ratio": res.ratio,
                "cpu_ratio": res.cpu_ratio,
            }
    if "controllers" in suites:
        from .bench.controllers import format_controllers, run_controllers

        rows = run_controllers(args.controller_swarms, duration=args.duration,
                               names=tuple(args.controllers or CONTROLLER_ROWS))  # fmt: skip
        print(format_controllers(rows), flush=True)
        payload["controllers"] = [dataclasses.asdict(r) for r in rows]
    if "versus" in suites and not args.baseline:
        print("versus: skipped (give --baseline DIR, another checkout to compare with)")
    elif "versus" in suites:
        from .bench.versus import format_versus, run_versus

        rows = run_versus(args.baseline, rounds=args.versus_rounds, duration=args.duration,
                          side_by_side=args.versus_side_by_side)  # fmt: skip
        print(format_versus(rows, f"baseline {args.baseline}"), flush=True)
        payload["versus"] = {"baseline": str(args.baseline), "mode": _versus_mode(args),
                             "rows": [dataclasses.asdict(r) | {"ratio": r.ratio}
                                      for r in rows]}  # fmt: skip
    if "width" in suites and arch != "cpu":
        print("width: skipped (it times the CPU backend)")
    elif "width" in suites:
        from .bench.versus import format_versus, run_width

        info, rows = run_width(rounds=args.versus_rounds, duration=args.duration,
                               side_by_side=args.versus_side_by_side)  # fmt: skip
        forced = info.get("vector_width") or "none"
        print(f"width: LLVM names this CPU {info.get('llvm_cpu') or '?'!r}; widest forced "
              f"width {forced}", flush=True)  # fmt: skip
        print(format_versus(rows, "Taichi's own width", this="auto width"), flush=True)
        payload["width"] = {"backend": info, "mode": _versus_mode(args),
                            "rows": [dataclasses.asdict(r) | {"ratio": r.ratio}
                                     for r in rows]}  # fmt: skip
    if "peers" in suites:
        import importlib.util

        missing = [m for m in ("torch", "vmas", "gymnasium") if importlib.util.find_spec(m) is None]
        if missing:
            print(f"peers: skipped ({', '.join(missing)} not installed: pip install -e "
                  "'.[peers]', about 1 GB with torch)")  # fmt: skip
        else:
            from .bench.peers import format_peers, run_peers

            rows = run_peers(args.peers_sizes or None, steps=args.peers_steps)
            print(format_peers(rows), flush=True)
            payload["peers"] = [dataclasses.asdict(r) | {"env_ratio": r.env_ratio,
                                                         "eval_ratio": r.eval_ratio}
                                for r in rows]  # fmt: skip
    if "agreement" in suites:
        if arch == "cpu":
            print("agreement: skipped (it compares --arch with cpu; give a GPU --arch)")
        else:
            from .bench.agreement import run_agreement

            payload["agreement"] = run_agreement("cpu", arch)
    if args.out:
        from .study.fsio import write_atomic

        write_atomic(args.out, json.dumps(payload, indent=1, default=float))
        print(f"written: {args.out}")
    return 0


def cmd_evolve(args: argparse.Namespace) -> int:
    from .study.experiment import ExperimentConfig

    exp = ExperimentConfig.from_toml(args.config) if args.config else ExperimentConfig()
    exp = exp.with_overrides(
        arenas=tuple(args.arena) if args.arena else None, runs=args.runs,
        duration=args.duration, generations=args.generations, population=args.population,
        seed=args.seed, arch=args.arch,
        fast_math=None if args.fast_math is None else args.fast_math == "on",
    )  # fmt: skip
    out = Path(args.out) if args.out else Path("runs") / exp.name
    spec = _cluster_spec(args, args.config)
    from .sim.limits import check_fits

    if spec is None:  # a cluster checks each work unit's batch, on its workers
        # memory (the simulators' and MAP-Elites' archives), before Taichi starts and before
        # any file is written
        check_fits(exp.simulators(), extra=exp.optimiser_arrays(exp.total_runs))
    from .study.lock import experiment_lock

    with experiment_lock(out, "evolve"):  # a second writer is refused before Taichi starts
        return _evolve(args, exp, out, spec)


def _evolve(args: argparse.Namespace, exp, out: Path, spec=None) -> int:
    with interrupts.deferred():  # imports Taichi: only once the input is checked
        from .study.evolve import run_evolution, saved_generations
        from .study.fsio import FileSystemError
        from .study.summary import format_summary, summarize

        if spec is None:  # on a cluster, Taichi starts in the workers only
            _init(args, exp)
    if spec is None:
        info = backend.backend_info()
        where = f"backend {info['arch']} ({info['device']})"
    else:
        where = f"arch {exp.arch} on {spec.describe(exp.total_runs)}"
    print(f"experiment {exp.name!r}: arenas {list(exp.arenas)}, {exp.runs} runs, "
          f"{exp.generations} generations x {exp.population} candidates x "
          f"{exp.repetitions} repetitions of {exp.sim_config(exp.arenas[0]).duration:g} s; "
          f"{where} -> {out}")  # fmt: skip
    t = time.perf_counter()
    try:
        if spec is None:
            run_evolution(exp, out, resume=args.resume, overwrite=args.overwrite,
                          show_progress=not args.quiet)  # fmt: skip
        else:
            from .study import cluster

            summary = cluster.evolve(exp, out, spec, resume=args.resume,
                                     overwrite=args.overwrite,
                                     show_progress=not args.quiet)  # fmt: skip
        print(f"evolution finished in {time.perf_counter() - t:.1f} s")
        print(format_summary(summarize(out) if spec is None else summary))
        interrupts.check()  # a signal whose exception Python swallowed still ends it here
    except BaseException as exc:
        signum = interrupts.caught() if interrupts.received() else None
        if signum is None and not isinstance(exc, FileSystemError):
            raise
        state = _saved(out, saved_generations(out, exp), exp.generations)
        if signum is None:  # a full disk or a read-only file system: and what is saved
            raise FileSystemError(exc.field, f"{exc.message} ({state[1]})") from None
        print(f"interrupted ({signal.Signals(signum).name}){state[0]}", file=sys.stderr)
        return 128 + signum
    print(f"run logs: {out}/arena*/run*.h5; summary: {out / 'summary.json'}")
    return 0


def _saved(out: Path, held: tuple[int, int] | None, planned: int) -> tuple[str, str]:
    """What an interrupted or failed `evolve` leaves in `out` (from the fewest and most
    generations its runs hold), in words that are true now: the end of the line after
    "interrupted (SIGINT)", and the same for the parentheses after an error."""
    resume = f"--resume --out {out}"
    if held is None:
        return " before anything was written", "nothing was written"
    fewest, most = held
    if fewest == 0:
        again = f"{resume} starts at generation 0"
        if most == 0:
            return f" before any generation was saved; {again}", f"no generation is saved; {again}"
        return (f" before every run had saved a generation; {again}",
                f"not every run has saved a generation; {again}")  # fmt: skip
    if fewest >= planned:
        text = f"all {fewest} generations are saved; {resume} finishes the experiment"
        return f": {text}", text
    which = f"generations 0–{fewest - 1} are" if fewest > 1 else "generation 0 is"
    return f": {which} saved; continue with {resume}", f"{which} saved; continue with {resume}"


def cmd_summary(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        from .study.rundir import load_experiment, writer_lock
        from .study.summary import format_summary, summarize

    exp = load_experiment(args.runs_dir)
    path = Path(args.runs_dir) / "summary.json"
    with writer_lock(args.runs_dir, "summary", path):  # refused at once, before Taichi starts
        with interrupts.deferred():
            _init(args, exp)
        print(format_summary(summarize(args.runs_dir)))
    print(f"written: {path}")
    return 0


def cmd_retest(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        from .study.behaviour import is_controllers_file, read_controllers
        from .study.experiment import RetestConfig, table_values
        from .study.rundir import load_experiment, writer_lock

    flags = dict(repetitions=args.repetitions, duration=args.duration, seed=args.seed,
                 arenas=tuple(args.arena) if args.arena else None,
                 spawn_box_rule=args.spawn_box_rule)  # fmt: skip
    if args.command == "scalability":
        flags["sizes"] = tuple(args.sizes) if args.sizes else None
    if args.command == "behaviour":
        flags["measures"] = True if args.measures else None
    spec = _cluster_spec(args, args.config)
    if args.command == "behaviour" and is_controllers_file(args.runs_dir):
        # the controllers a recording played: its settings, then the TOML table and the flags
        exp, _, stored, _ = read_controllers(args.runs_dir)
        stored = {k: tuple(v) if isinstance(v, list) else v for k, v in stored.items()
                  if k != "kind"}  # fmt: skip
        given = table_values(RetestConfig, "behaviour", args.config, flags, exclude={"kind"})
        rc = RetestConfig(kind="behaviour", **{**stored, **given})
        out = Path(args.out) if args.out else Path(args.runs_dir).parent / "behaviour.h5"
        lock = contextlib.nullcontext()  # record_behaviour locks an experiment it lies in
    else:
        rc = RetestConfig.load(args.command, args.config, **flags)
        exp = load_experiment(args.runs_dir)
        out = Path(args.out) if args.out else Path(args.runs_dir) / f"{args.command}.h5"
        lock = writer_lock(args.runs_dir, args.command, out)
    with lock, contextlib.ExitStack() as stack:
        with interrupts.deferred():  # imports Taichi: only once the input is checked
            from .study.behaviour import record_behaviour
            from .study.retests import run_retest

            if spec is None:
                info = _init(args, exp)
        units = None
        if spec is None:
            print(f"backend: {info['arch']} ({info['device']})")
        else:  # the conditions run on the workers, Taichi starts only there
            from .study.cluster import Units

            units = stack.enter_context(Units(spec, args.arch or exp.arch,
                                              _fast_math(args, exp)))  # fmt: skip
            print(f"cluster: {spec.describe()} (arch {args.arch or exp.arch})")
        if args.command == "behaviour":
            record_behaviour(args.runs_dir, rc, out=out, overwrite=args.overwrite, units=units)
        else:
            run_retest(args.command, args.runs_dir, rc, out=out, overwrite=args.overwrite,
                       units=units)  # fmt: skip
    return 0


def cmd_ratios(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        from .study.ratios import RatiosConfig
        from .study.rundir import load_experiment, writer_lock

    rc = RatiosConfig.load(
        args.config, repetitions=args.repetitions, duration=args.duration, seed=args.seed,
        ratios=tuple(args.ratios) if args.ratios else None,
        distances=tuple(args.distances) if args.distances else None,
        arenas=tuple(args.arena) if args.arena else None,
    )  # fmt: skip
    exp = load_experiment(args.runs_dir)
    out = Path(args.out) if args.out else Path(args.runs_dir) / "ratios.h5"
    with writer_lock(args.runs_dir, "ratios", out):  # refused at once, before Taichi starts
        with interrupts.deferred():
            from .study.ratios import run_ratios

            info = _init(args, exp)
        print(f"backend: {info['arch']} ({info['device']})")
        run_ratios(args.runs_dir, rc, out=out, overwrite=args.overwrite)
    return 0


def cmd_robustness(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        from .study.robustness import RobustnessConfig, check_times, study_controllers
        from .study.rundir import load_experiment, writer_lock

    rc = RobustnessConfig.load(
        args.config, repetitions=args.repetitions, duration=args.duration, seed=args.seed,
        noise_levels=tuple(args.noise_levels) if args.noise_levels else None,
        failure_fractions=tuple(args.failure_fractions) if args.failure_fractions else None,
        failure_mode=args.failure_mode, switches=tuple(args.switches) if args.switches else None,
        arenas=tuple(args.arena) if args.arena else None,
    )  # fmt: skip
    exp = load_experiment(args.runs_dir)
    check_times(rc, [exp.sim_config(a) for a in exp.arenas])  # before Taichi starts, too
    if args.reference:
        study_controllers(args.reference, exp)  # a bad file is refused before Taichi starts
    out = Path(args.out) if args.out else Path(args.runs_dir) / "robustness.h5"
    with writer_lock(args.runs_dir, "robustness", out):  # refused at once, before Taichi starts
        with interrupts.deferred():
            from .study.robustness import run_robustness

            info = _init(args, exp)
        print(f"backend: {info['arch']} ({info['device']})")
        run_robustness(args.runs_dir, rc, reference=args.reference, out=out,
                       overwrite=args.overwrite)  # fmt: skip
    return 0


def cmd_adaptive(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        from .study.adaptive import AdaptiveConfig
        from .study.rundir import load_experiment, writer_lock

    rc = AdaptiveConfig.load(
        args.config, repetitions=args.repetitions, duration=args.duration, seed=args.seed,
        distances=tuple(args.distances) if args.distances else None,
    )  # fmt: skip
    exp = load_experiment(args.runs_dir)
    load_experiment(args.baseline)
    out = Path(args.out) if args.out else Path(args.runs_dir) / "adaptive.h5"
    with writer_lock(args.runs_dir, "adaptive", out):  # refused at once, before Taichi starts
        with interrupts.deferred():
            from .study.adaptive import run_adaptive

            info = _init(args, exp)
        print(f"backend: {info['arch']} ({info['device']})")
        run_adaptive(args.runs_dir, args.baseline, rc, out=out)
    return 0


def cmd_calibrate(args: argparse.Namespace) -> int:
    from .study.calibrate import CalibrationConfig, load_logged

    flags = dict(evaluations=args.evaluations, seed=args.seed, repetitions=args.repetitions,
                 fit_runs=tuple(args.fit_runs) if args.fit_runs else None,
                 holdout_runs=tuple(args.holdout_runs) if args.holdout_runs is not None else None,
                 generations=tuple(args.generations) if args.generations else None)  # fmt: skip
    cc = CalibrationConfig.from_toml(args.config, **flags)
    if args.study is None:  # the study's own logs, shipped with the package
        from .data import STUDY_EVOLUTION

        args.study = str(STUDY_EVOLUTION)
    load_logged(args.study)  # check the data before Taichi starts, and the log of --out
    from .study.calibrate import Evaluations, log_key

    Evaluations(Path(args.out) / "calibration.h5", list(cc.fit), log_key(cc, args.study))
    from .study.lock import experiment_lock

    # one writer per --out: two calibrations there would append to one log and overwrite each
    # other's results; the second is refused before Taichi starts
    with experiment_lock(args.out, "calibrate"):
        return _calibrate(args, cc)


def _calibrate(args: argparse.Namespace, cc) -> int:
    from .study.calibrate import calibrate

    info = _init(args)
    print(
        f"calibrate {list(cc.fit)} on {args.study} (fit runs {list(cc.fit_runs)}, held out "
        f"{list(cc.holdout_runs)}); backend {info['arch']} ({info['device']}) -> {args.out}"
    )
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=cc.evaluations + 2 * len(cc.fit), desc="calibrate", unit="eval")
    best = [math.inf]

    def progress(x, value):
        best[0] = min(best[0], value[0])
        if bar is not None:
            bar.set_postfix_str(f"loss {value[0]:.2f} (best {best[0]:.2f}) worst {value[1]:.2f}")
            bar.update(1)

    t = time.perf_counter()
    result = calibrate(args.study, args.out, cc, progress=progress,
                       echo=(lambda s: None) if args.quiet else print)  # fmt: skip
    if bar is not None:
        bar.close()
    import matplotlib

    matplotlib.use("Agg")
    from .analysis.figures_calibration import plot_calibration
    from .analysis.style import save_figure

    saved = save_figure(plot_calibration(result), Path(args.out) / "calibration")
    print(f"calibration finished in {time.perf_counter() - t:.0f} s: {result['parameters']}")
    print(
        f"written: {Path(args.out) / 'calibration.json'}, residuals.md, "
        f"{', '.join(Path(p).name for p in saved)}"
    )
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        import matplotlib

        matplotlib.use("Agg")
        from .analysis.report import write_report

    write_report(args.runs_dir, out=args.out, formats=args.formats, html=args.html,
                 replay_every=args.replay_every,
                 replay_repetitions=args.replay_repetitions)  # fmt: skip
    return 0


def cmd_animate(args: argparse.Namespace) -> int:
    with interrupts.deferred():
        import matplotlib

        matplotlib.use("Agg")
        from .analysis.animation import animate
        from .analysis.loaders import behaviour_arenas

    from .config import check_file

    src = Path(args.behaviour)
    check_file("BEHAVIOUR_H5", src / "behaviour.h5" if src.is_dir() else src,
               " (written by `taichi-swarm behaviour`)")  # fmt: skip
    if args.out and Path(args.out).suffix.lower() == ".html":  # the in-page replay
        from .analysis.replay import write_replay

        write_replay(src, args.out, [args.arena] if args.arena is not None else None,
                     every=args.every, repetitions=None, every_flag="--every")  # fmt: skip
        print(f"written: {args.out}")
        return 0
    arena = args.arena if args.arena is not None else behaviour_arenas(src)[0]
    out = Path(args.out) if args.out else Path(f"swarm_arena{arena:g}.gif")
    animate(src, arena, out, repetition=args.repetition, fps=args.fps, every=args.every,
            trail=args.trail)  # fmt: skip
    print(f"written: {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="taichi-swarm",
        description="Evolve and analyse robot-swarm controllers (docs/model.md).",
    )
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("bench", help="time the paper's evaluation on Taichi and the reference")
    _add_arch(p)
    p.add_argument("--suite", nargs="+", choices=BENCH_SUITES, default=["main"], help=(
        "main: the paper's evaluation table (default); growth: cost over S and N (both models, "
        "large swarms, memory per robot); memory: peak memory; agreement: --arch against cpu; "
        "fastmath: the cost of fast-math off; "
        "controllers: each controller's compile time and cost; versus: against --baseline's "
        "checkout; width: the vector width init forces on this CPU against Taichi's own; "
        "peers: against VMAS (the peers extra); all: every one but width"))  # fmt: skip
    p.add_argument("--swarms", type=int, nargs="+", help="batch sizes S (default: the table)")
    p.add_argument("--robots", type=int, nargs="+", help="swarm sizes N")
    p.add_argument(
        "--duration", type=float, default=STUDY_DURATION, help="simulated seconds (Taichi)"
    )
    p.add_argument("--ref-duration", type=float, default=5.0, help="simulated s (reference)")
    p.add_argument("--no-reference", action="store_true", help="skip the NumPy reference")
    p.add_argument("--preset", nargs="+", metavar="TOML", help="experiment TOMLs whose [sim] "
                   "model is timed beside the kinematic one (S = 1500, N = 14)")  # fmt: skip
    g = p.add_argument_group("growth", "the cost-growth tables (--suite growth)")
    g.add_argument("--growth-swarms", type=int, nargs="+", default=[1, 10, 100, 1000, 10000],
                   metavar="S", help="batch sizes at N = 14 (default 1 10 ... 10000)")  # fmt: skip
    g.add_argument("--growth-robots", type=int, nargs="+", default=[5, 14, 50, 200, 1000],
                   metavar="N", help="swarm sizes (default 5 14 50 200 1000)")  # fmt: skip
    g.add_argument("--growth-at-swarms", type=int, default=100, metavar="S",
                   help="the S of the series over N (default 100)")  # fmt: skip
    g.add_argument("--growth-work", type=float, default=1.5e9, metavar="W",
                   help="robot-pair-substeps per row (default 1.5e9, ~4 s on 2 cores)")  # fmt: skip
    g.add_argument("--growth-models", nargs="+", choices=list(GROWTH_MODELS),
                   default=list(GROWTH_MODELS), metavar="MODEL", help="models timed side by side "
                   "on every row, the reference on the first: kinematic (SimConfig()), paper "
                   "(runs/paper.toml's calibrated drive); default: both")  # fmt: skip
    large = " ".join(f"{S}x{N}" for S, N in GROWTH_LARGE)
    g.add_argument("--growth-large", nargs="*", default=[f"{S}x{N}" for S, N in GROWTH_LARGE],
                   metavar="SxN", help=f"the large swarms' rows (default {large}; none when given "
                   "no value)")  # fmt: skip
    full = " ".join(f"{S}x{N}" for S, N in GROWTH_FULL)
    g.add_argument("--growth-full", nargs="*", default=[f"{S}x{N}" for S, N in GROWTH_FULL],
                   metavar="SxN", help=f"the whole 600 s evaluations' rows (default {full}; none "
                   "when given no value)")  # fmt: skip
    g = p.add_argument_group("memory", "peak memory (--suite memory)")
    g.add_argument("--memory-swarms", type=int, default=1500, metavar="S",
                   help="swarms of the generation and recording (default 1500)")  # fmt: skip
    g.add_argument("--memory-duration", type=float, default=STUDY_DURATION, metavar="SECONDS",
                   help="simulated s (default: the study's 600; same peak past 100)")  # fmt: skip
    g = p.add_argument_group(
        "fastmath",
        "fast-math on against off in alternating fresh "
        "processes (--suite fastmath), the first --preset's model",
    )
    g.add_argument("--fastmath-rounds", type=int, default=3, metavar="K",
                   help="timings each way (default 3)")  # fmt: skip
    g.add_argument("--fastmath-swarms", type=int, default=1500, metavar="S",
                   help="swarms of 14 robots for --duration (default 1500)")  # fmt: skip
    g = p.add_argument_group("controllers", "compile time and cost of each built-in "
                             "controller on the homo problem (--suite controllers)")  # fmt: skip
    g.add_argument("--controller-swarms", type=int, default=500, metavar="S",
                   help="swarms of 20 robots for --duration (default 500)")  # fmt: skip
    rows = "; ".join(CONTROLLER_ROWS)
    g.add_argument("--controllers", nargs="+", metavar="NAME", choices=CONTROLLER_ROWS,
                   help=f"only these rows (default all: {rows})")  # fmt: skip
    g = p.add_argument_group("versus", "this checkout against another, alternating fresh "
                             "processes (--suite versus)")  # fmt: skip
    g.add_argument("--baseline", metavar="DIR", help="the other checkout (e.g. a git worktree "
                   "of an earlier commit)")  # fmt: skip
    g.add_argument("--versus-rounds", type=int, default=2, metavar="K",
                   help="timings each way, here and in --suite width (default 2)")  # fmt: skip
    g.add_argument("--versus-side-by-side", action="store_true",
                   help="time both sides at the same time, case by case, one Taichi thread on "
                   "a core of its own each (needs 2 CPUs; rates per core), here and in --suite "
                   "width; the default alternates processes that use every thread")  # fmt: skip
    g = p.add_argument_group("peers", "the study's workload here and in VMAS (--suite peers; "
                             "the peers extra)")  # fmt: skip
    g.add_argument("--peers-sizes", nargs="+", type=_swarm_size, metavar="SxN",
                   help="swarms x robots per row (default 100x14 1500x14 100x200)")  # fmt: skip
    g.add_argument("--peers-steps", type=int, default=20, metavar="K",
                   help="VMAS steps per timing for N <= 32 (default 20; 2 beyond)")  # fmt: skip
    p.add_argument("--out", default=None, help="write every suite's rows as JSON here")
    _add_config(p, "bench")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("evolve", help="evolve controllers (DE) into runs/<experiment>/")
    p.add_argument(
        "--config",
        help="experiment TOML, e.g. runs/quick.toml (default: the built-in defaults, the study's "
        "model and DE with 4 runs per arena, into runs/default)",
    )
    p.add_argument("--arena", type=float, nargs="+", help="arena sizes in m")
    p.add_argument("--runs", type=int, help="evolution runs per arena")
    p.add_argument("--duration", type=float, help="seconds per evaluation")
    p.add_argument("--generations", type=int, help="generations (iterations), generation 0 "
                   "included")  # fmt: skip
    p.add_argument("--population", type=int, help="candidates per generation: DE population, "
                   "CMA-ES popsize, MAP-Elites batch over all emitters")  # fmt: skip
    p.add_argument("--seed", type=int, help="experiment seed")
    p.add_argument("--out", help="output directory (default runs/<name>)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted experiment")
    p.add_argument("--overwrite", action="store_true", help="replace an existing experiment")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_arch(p)
    _add_cluster(p)
    p.set_defaults(func=cmd_evolve)

    p = sub.add_parser("summary", help="summarise an evolution experiment (re-tests, statistics)")
    p.add_argument("runs_dir", help="experiment directory, e.g. runs/quick")
    _add_config(p, "summary")
    _add_arch(p)
    p.set_defaults(func=cmd_summary)

    retests = {
        "crossval": "each arena's best controller in every arena",
        "scalability": "each best controller with other swarm sizes",
        "behaviour": "record each best controller's collective behaviour",
    }
    for name, text in retests.items():
        p = sub.add_parser(name, help=f"re-test: {text}")
        where = "experiment directory, e.g. runs/quick"
        if name == "behaviour":  # the controllers a recording played, where the runs are not
            where += ", or the behaviour_controllers.json written beside a behaviour.h5"
        p.add_argument("runs_dir", help=where)
        p.add_argument("--config", help="TOML file with a [" + name + "] table")
        p.add_argument("--repetitions", type=int, help="held-out spawns per condition")
        p.add_argument("--arena", type=float, nargs="+", help="arena sizes in m (default: all)")
        if name == "scalability":
            p.add_argument("--sizes", type=int, nargs="+", help="swarm sizes (default 5 14 50)")
        if name == "behaviour":
            p.add_argument("--measures", action="store_true", help="also record the behaviour "
                           "measures (alignment, cohesion, ...; docs/model.md)")  # fmt: skip
        p.add_argument("--duration", type=float, help="seconds per evaluation")
        p.add_argument("--spawn-box-rule", choices=SPAWN_BOX_RULES, help="the re-test's spawn "
                       "box (default: the experiment's; 'scaled' where an L/10 box cannot hold "
                       "the swarm)")  # fmt: skip
        p.add_argument("--seed", type=int, help="seed of the held-out spawns (default: the "
                       "experiment's)")  # fmt: skip
        p.add_argument("--out", help=f"output file (default RUNS_DIR/{name}.h5)")
        p.add_argument("--overwrite", action="store_true", help="recompute a finished re-test")
        _add_arch(p)
        _add_cluster(p)
        p.set_defaults(func=cmd_retest)

    p = sub.add_parser("ratios", help="re-test: each two-group controller with other group "
                       "mixes and spawn distances (the heterogeneous follow-up)")  # fmt: skip
    p.add_argument("runs_dir", help="experiment directory of a two-group experiment")
    p.add_argument("--config", help="TOML file with a [ratios] table")
    p.add_argument("--repetitions", type=int, help="held-out spawns per cell (default 60)")
    p.add_argument("--ratios", type=float, nargs="+", help="shares r of controller 0 "
                   "(default 0 0.25 0.5 0.75 1)")  # fmt: skip
    p.add_argument("--distances", type=float, nargs="+", help="spawn distance fractions s "
                   "(default 0 0.25 0.5 0.75 1)")  # fmt: skip
    p.add_argument("--arena", type=float, nargs="+", help="arena sizes in m (default: all)")
    p.add_argument("--duration", type=float, help="seconds per evaluation")
    p.add_argument("--seed", type=int, help="seed of the held-out spawns")
    p.add_argument("--out", help="output file (default RUNS_DIR/ratios.h5)")
    p.add_argument("--overwrite", action="store_true", help="recompute a finished re-test")
    _add_arch(p)
    p.set_defaults(func=cmd_ratios)

    p = sub.add_parser("robustness", help="re-test: each best controller under sensor noise, "
                       "robot failures and a field switch (the reality gap)")  # fmt: skip
    p.add_argument("runs_dir", help="experiment directory, e.g. runs/paper")
    p.add_argument("--config", help="TOML file with a [robustness] table")
    p.add_argument("--reference", help="also re-test the study's best controllers, e.g. "
                   "taichi_swarm/data/original_best_controllers.json")  # fmt: skip
    p.add_argument("--repetitions", type=int, help="held-out spawns per condition (default 30)")
    p.add_argument("--noise-levels", type=float, nargs="+", help="multiples of the real "
                   "Thymios' sensor noise (default 0 1 2 4)")  # fmt: skip
    p.add_argument("--failure-fractions", type=float, nargs="+", help="fractions of robots "
                   "that fail (default 0 0.1 0.25 0.5)")  # fmt: skip
    p.add_argument("--failure-mode", help="stop, dark or blind (default stop)")
    p.add_argument("--switches", nargs="+", help="landscapes the field switches to, or none "
                   "(default none circle_corner)")  # fmt: skip
    p.add_argument("--arena", type=float, nargs="+", help="arena sizes in m (default: all)")
    p.add_argument("--duration", type=float, help="seconds per evaluation")
    p.add_argument("--seed", type=int, help="seed of the held-out spawns")
    p.add_argument("--out", help="output file (default RUNS_DIR/robustness.h5)")
    p.add_argument("--overwrite", action="store_true", help="recompute a finished re-test")
    _add_arch(p)
    p.set_defaults(func=cmd_robustness)

    p = sub.add_parser("adaptive", help="re-test: the adaptive controller (both of a two-group "
                       "experiment's controllers in every robot) against fixed ones")  # fmt: skip
    p.add_argument("runs_dir", help="the two-group experiment, e.g. runs/hetero")
    p.add_argument("--baseline", required=True, help="the homogeneous experiment, e.g. runs/homo")
    p.add_argument("--config", help="TOML file with an [adaptive] table")
    p.add_argument("--repetitions", type=int, help="held-out spawns per distance (default 60)")
    p.add_argument("--distances", type=float, nargs="+", help="spawn distance fractions s "
                   "(default 0 0.25 0.5 0.75 1)")  # fmt: skip
    p.add_argument("--duration", type=float, help="seconds per evaluation")
    p.add_argument("--seed", type=int, help="seed of the held-out spawns")
    p.add_argument("--out", help="output file (default RUNS_DIR/adaptive.h5)")
    _add_arch(p)
    p.set_defaults(func=cmd_adaptive)

    p = sub.add_parser("calibrate", help="fit the model's drive mechanisms to logged fitness "
                       "of known genomes (e.g. the study's Isaac Gym runs)")  # fmt: skip
    p.add_argument("study", metavar="STUDY_H5", nargs="?", help="logged genomes and fitness "
                   "(default: the study's, taichi_swarm/data/study_evolution.h5)")  # fmt: skip
    p.add_argument("--out", required=True, help="output directory (parameters, residuals, "
                   "figure, evaluation log; a rerun replays the log)")  # fmt: skip
    p.add_argument("--config", help="TOML file with a [calibrate] table (parameters to fit and "
                   "their start values, the fixed model, runs, budget)")  # fmt: skip
    p.add_argument("--evaluations", type=int, help="CMA-ES budget (loss evaluations)")
    p.add_argument("--fit-runs", type=int, nargs="+", help="runs to fit (default 0-13)")
    p.add_argument("--holdout-runs", type=int, nargs="*", help="runs held out (default 14-19)")
    p.add_argument("--generations", type=int, nargs="+", help="logged generations to use")
    p.add_argument("--repetitions", type=int, help="spawns per genome, minimum taken (2)")
    p.add_argument("--seed", type=int, help="seed of the scoring spawns and of CMA-ES")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_arch(p)
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("report", help="figures (PNG, PDF) and report.md into RUNS_DIR/report/")
    p.add_argument("runs_dir", help="experiment directory, e.g. runs/quick")
    p.add_argument("--out", help="output directory (default RUNS_DIR/report)")
    p.add_argument("--formats", nargs="+", default=["png", "pdf"], help="png pdf svg")
    p.add_argument(
        "--html",
        action="store_true",
        help="also report.html: one self-contained "
        "page with the figures, the provenance and a replay of behaviour.h5",
    )
    p.add_argument(
        "--replay-every",
        type=int,
        default=10,
        help="the replay's frame stride in "
        "controller periods (default 10: one frame per simulated second)",
    )
    p.add_argument(
        "--replay-repetitions",
        type=int,
        default=1,
        help="recordings of each arena in the replay (default 1)",
    )
    _add_config(p, "report")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "animate",
        help="animate a behaviour recording (GIF, MP4 via ffmpeg, or "
        "HTML: a self-contained page replaying every arena)",
    )
    p.add_argument("behaviour", metavar="BEHAVIOUR_H5", help="RUNS_DIR/behaviour.h5")
    p.add_argument("--arena", type=float, help="arena in m (default: the smallest recorded)")
    p.add_argument(
        "--out",
        help="output .gif, .mp4 or .html (default swarm_arena<L>.gif; "
        ".html: every arena unless --arena, every repetition)",
    )
    p.add_argument("--repetition", type=int, default=0, help="which recorded spawn (default 0)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (default 20)")
    p.add_argument("--every", type=int, default=10, help="frame stride in 0.1 s periods "
                   "(default 10: one frame per simulated second)")  # fmt: skip
    p.add_argument("--trail", type=float, default=10.0, help="trail length in s (default 10)")
    _add_config(p, "animate")
    p.set_defaults(func=cmd_animate)
    return parser


def _add_config(p: argparse.ArgumentParser, table: str) -> None:
    p.add_argument("--config", help=f"TOML file whose [{table}] table sets this command's flags "
                   "(names as the flags, - as _); flags given here win")  # fmt: skip


def _table_flags(parser: argparse.ArgumentParser, command: str):
    """A sub-command's parser and the flags a [command] table may set (their dests)."""
    sub = next(a for a in parser._subparsers._group_actions if a.dest == "command")
    subparser = sub.choices[command]
    settable = {a.dest for a in subparser._actions if a.option_strings and a.dest != "help"}
    return subparser, settable - {"config"}


def apply_config(parser: argparse.ArgumentParser, argv: list[str] | None, args) -> None:
    """Fill the flags of `summary`, `report`, `animate` and `bench` that the command line did
    not give from the [command] table of --config (docs/api.md: --config everywhere). For
    `evolve`, whose experiment file may hold all those tables and the re-tests', check them
    now as their own commands would (it ignored them: a typo surfaced after the evolution)."""
    from .study.experiment import COMMAND_TABLES

    if not args.config:
        return
    from .config import check_keys, load_toml

    if args.command == "evolve":
        from .study.experiment import check_retest_tables

        data = load_toml(args.config)
        for command in COMMAND_TABLES:
            if command in data:
                check_keys(data[command], _table_flags(parser, command)[1],
                           f"{args.config} [{command}]")  # fmt: skip
        check_retest_tables(args.config)
        return
    if args.command not in COMMAND_TABLES:
        return
    table = load_toml(args.config).get(args.command, {})
    subparser, settable = _table_flags(parser, args.command)
    check_keys(table, settable, f"{args.config} [{args.command}]")
    # which flags the command line gave: parse again with every default unset
    given = argparse.Namespace()
    for action in subparser._actions:
        setattr(given, action.dest, None)
    subparser.parse_known_args(list(argv if argv is not None else sys.argv[1:])[1:], given)
    for name, value in table.items():
        if getattr(given, name) is None:
            setattr(args, name, value)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr if file is None else file)


# Library parameters as the command line names them (FieldError.field, and `name` in messages).
FLAGS = {"out_dir": "--out", "resume": "--resume", "overwrite": "--overwrite",
         "generations": "--generations"}  # fmt: skip


def _flag_words(exc: Exception) -> str:
    """An error in the command line's words: a FieldError's field and the `parameters` its
    message names become flags."""
    if not isinstance(exc, FieldError):
        return str(exc)
    message = exc.message
    for name, flag in FLAGS.items():
        message = message.replace(f"`{name}`", flag)
    return f"{FLAGS.get(exc.field, exc.field)}: {message}"


def main(argv: list[str] | None = None) -> int:
    """The command line: one command, with SIGINT and SIGTERM handled alike throughout
    (`study.interrupts`): an interrupt exits with 128 + the signal's number and one line, never a
    traceback, and leaves no file half-written. Run as the program (argv None), it ends Taichi
    before Python's exit does (`backend.shutdown`)."""
    _startup.uninstall()  # the imports are done: study.interrupts takes over from here
    try:
        with interrupts.handling(program=argv is None) as box:  # argv None: the program itself
            try:
                box["exit_status"] = _run(argv)
                interrupts.check()  # a signal whose exception Python swallowed
                interrupts.finished()
            except BaseException as exc:
                interrupts.finished()
                signum = interrupts.caught() if interrupts.received() else None
                if signum is None or isinstance(exc, SystemExit):
                    raise
                print(f"interrupted ({signal.Signals(signum).name}); no file was left "
                      "half-written", file=sys.stderr)  # fmt: skip
                box["exit_status"] = 128 + signum
    finally:
        if argv is None:  # a signal from here on ends the process with its status at once
            backend.shutdown()
    return box["exit_status"]


def _run(argv: list[str] | None) -> int:
    warnings.showwarning = _one_line_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        apply_config(parser, argv, args)
        return int(args.func(args) or 0)
    except (ValueError, RuntimeError) as exc:
        if interrupts.received():
            raise
        print(f"error: {_flag_words(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system: one line naming the path, as PathError does
        if interrupts.received():
            raise
        from .study.fsio import path_error

        where = exc.filename or exc.filename2 or "file system"
        print(f"error: {_flag_words(path_error(exc, where))}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
