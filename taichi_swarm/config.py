"""Simulation configuration: one frozen dataclass, every number of docs/model.md §1–4 a field.

`SimConfig` is validated on construction: a bad value raises a one-line `ValueError` that names
the field and what it accepts. `from_dict` rejects unknown keys, so a typo in a TOML file is an
error rather than a silently ignored setting. `to_dict` / `to_json` give what every HDF5 file
stores, and `from_dict(cfg.to_dict()) == cfg`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
import stat
import tomllib
import warnings
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any, NoReturn

LANDSCAPES = ("circle", "linear", "bimodal", "map",
              # the follow-ups' maps by formula (docs/followups.md, docs/model.md)
              "circle_corner", "bimodal_equal", "linear_falling", "linear_sym")  # fmt: skip
# How a map file's array lies on the arena (matplotlib's `origin`): "upper", row 0 is the top
# edge y = L, as an image viewer or imshow(arr) shows it; "lower", row 0 is y = 0 (row = y cell).
MAP_ORIGINS = ("upper", "lower")
# Where a spawn box is centred (docs/model.md §6 step 1; docs/followups.md): "ring" at
# spawn_distance L from the centre, "corner" on an arc round the (0, 0) corner, "line_y" on the
# line y = L/2 + 0.4 L, "line_x" on x = L/2 + 0.4 L; "auto": the landscape's rule below.
SPAWN_RULES = ("auto", "ring", "corner", "line_x", "line_y")
AUTO_SPAWN_RULE = {"circle": "ring", "linear": "ring", "bimodal": "ring", "map": "ring",
                   "circle_corner": "corner", "bimodal_equal": "line_y",
                   "linear_falling": "line_x", "linear_sym": "line_x"}  # fmt: skip
SPAWN_BOX_RULES = ("scaled", "arena_tenth")  # side spawn_box sqrt(N / 14), or L / 10
FIELD_MOTIONS = ("none", "line", "circle")
# Built-in controllers (docs/controllers.md): the study's reservoir networks "original" and
# "paper", a multilayer perceptron "mlp" and the Hebbian network "hebbian" (docs/controllers.md
# "hebbian"); any other value names a plug-in class, "package.module:Class" (`ControllerLayout.of`).
CONTROLLERS = ("original", "paper", "mlp", "hebbian")
RESERVOIRS = ("original", "paper")
MLP_ACTIVATIONS = ("tanh", "softplus", "relu", "sigmoid")
MLP_MAX_WIDTH = 32  # units per hidden layer: the weights live in thread-local arrays
MLP_MAX_LAYERS = 4  # hidden layers (compile time grows with the unrolled products)
HEBBIAN_SYNAPSES = 9 * 9 + 9 * 9 + 2 * 9  # 9 -> 9 -> 9 -> 2, no biases
NEIGHBOUR_SEARCHES = ("auto", "all_pairs", "grid")
ORDER_NEIGHBOURS = ("all", "perceived")
# Behaviour measures' cohesion and separation (docs/model.md "Behaviour measures"):
# "corrected" is the MAP-Elites code's (4b, 5b), "original" the GECCO 2022-2024 code's (4a, 5a).
MEASURE_DEFINITIONS = ("corrected", "original")
# The swarm measures sampled every period (docs/model.md "Behaviour measures"; `sim.measures`
# defines them).
SWARM_MEASURES = ("alignment", "cohesion", "separation", "n_groups", "movement")
# A task's built-in terms (`sim.tasks`, docs/controllers.md "Adding a task"): the study's field
# value, the per-robot "dispersion", and each swarm measure; a plug-in is "package.module:fn".
TASK_TERMS = ("field", "dispersion") + SWARM_MEASURES
# Sensor noise sigmas (distance m, heading rad, field 0-255) of docs/model.md "Reality gap": the
# follow-up's Sensors.py ("simulation", which swaps the first two) and its logs ("measured").
NOISE_PROFILES = {
    "simulation": (0.004624489, 0.043254122, 12.75),
    "measured": (0.043254122, 0.004624489, 12.75),
}
DROPOUT = 26 / 1339  # the logged fraction of missing quadrant readings (docs/model.md)
FAILURE_MODES = ("stop", "dark", "blind")
# "auto" uses the uniform grid for swarms of more robots than this: at and below it all pairs (the
# lanes kernel, up to its 64 robots) are as fast or faster (measured crossover, docs/model.md).
GRID_THRESHOLD = 64
# The most robots in one swarm (docs/model.md, "Limits"): spawning and the neighbour grid scale
# linearly, but a 600 s rollout of 10 000 robots already takes about 20 s per swarm on 2 cores.
MAX_ROBOTS = 10_000
# The longest evaluation (docs/model.md, "Limits"): a simulated day, 144 times the study's 600 s
# (the study's swarm takes about half a CPU second per simulated day in a large batch on 2
# cores); beyond it a value is a typo (1e12 would compute until killed). MAX_SUBSTEPS is that day
# in the default 0.05 s substeps: a smaller dt may not make an evaluation longer than that.
MAX_DURATION = 86_400.0
MAX_SUBSTEPS = 1_728_000
N_INPUTS = 9  # s = [d0..d3 - 1, h0..h3 / pi, g / 127.5 - 1]   (docs/model.md §3)
N_HIDDEN = 9
N_OUTPUTS = 2
STUDY_DURATION = 600.0  # s: one evaluation of the study (docs/model.md §2)
GENOME_SIZE = N_OUTPUTS * N_HIDDEN  # W_out row-major: genes 0-8 -> a0 (speed), 9-17 -> a1 (turn)
# Heterogeneous swarms (docs/followups.md, docs/model.md "Heterogeneous swarms"): the
# most controllers (groups) per swarm; the lanes kernel holds all of them in thread-local arrays.
MAX_GROUPS = 4
GROUP_POLICIES = ("index", "adaptive")
# The adaptive controller's bands (docs/followups.md): field values T_k, and P_k, the
# probability of controller 0 in band k, of the simulation code and of the real robots' code.
ADAPTIVE_THRESHOLDS = (229.14699, 178.0845, 127.02098, 75.957306, 0.0)
ADAPTIVE_TABLES = {"sim": (1.0, 0.75, 0.75, 0.5, 0.5), "robots": (0.0, 0.25, 0.5, 0.75, 0.75)}
MAX_BANDS = 8


# The one set of validators: every config, flag and argument check of the package goes through
# these, so bad input always reads "<field>: expected <what is accepted>, got <value>".
class FieldError(ValueError):
    """Bad input, naming the field (a config key or a function parameter) it concerns; the
    message reads "field: what is wrong". Library words only: the command line translates
    `field` and the parameters named in backticks into its flags."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field, self.message = field, message


SHOWN = 200  # characters of a value that an error line echoes at most
SHOWN_ENTRIES = 20  # entries of a long list that it echoes


def shown(value: Any) -> str:
    """repr(value) short enough for an error line: a list or tuple of more than SHOWN_ENTRIES
    entries shows its first ones and its length ("[1.0, 2.0, ..., 20.0, ... (4000000 entries)]"),
    any other repr past SHOWN characters its start and its length."""
    if isinstance(value, list | tuple) and len(value) > SHOWN_ENTRIES:
        head = ", ".join(shown(v) for v in value[:SHOWN_ENTRIES])
        ends = "[]" if isinstance(value, list) else "()"
        return f"{ends[0]}{head}, ... ({len(value)} entries){ends[1]}"
    text = repr(value)
    if len(text) > SHOWN:
        return f"{text[:SHOWN]}... ({len(text)} characters)"
    return text


def shown_names(names: list[str]) -> str:
    """Names for an error line: all of them, or the first SHOWN_ENTRIES and how many more."""
    more = len(names) - SHOWN_ENTRIES
    head = ", ".join(shown(n)[1:-1] if isinstance(n, str) else shown(n)
                     for n in names[:SHOWN_ENTRIES])  # fmt: skip
    return head + (f" and {more} more" if more > 0 else "")


def fail(name: str, accepted: str, value: Any) -> NoReturn:
    """Raise the one-line error of a bad field: `name: expected accepted, got value` (a long
    value shortened: `shown`)."""
    raise FieldError(name, f"expected {accepted}, got {shown(value)}")


def is_int(value: Any) -> bool:
    """An integer (Python or NumPy), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def is_number(value: Any) -> bool:
    """A finite real number (int or float, Python or NumPy), not a bool."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


def check_int(name: str, value: Any, minimum: int = 1) -> int:
    if not is_int(value) or value < minimum:
        fail(name, f"an integer >= {minimum}", value)
    return int(value)


def check_positive(name: str, value: Any) -> float:
    if not is_number(value) or not value > 0:
        fail(name, "a positive number", value)
    return float(value)


def check_non_negative(name: str, value: Any) -> float:
    if not is_number(value) or not value >= 0:
        fail(name, "a number >= 0", value)
    return float(value)


def check_duration(name: str, value: Any) -> float:
    """Seconds of one evaluation: > 0 and at most MAX_DURATION (a simulated day)."""
    if not is_number(value) or not 0 < value <= MAX_DURATION:
        fail(name, f"seconds > 0 and at most {MAX_DURATION:g} (MAX_DURATION, a simulated day; "
             'docs/model.md "Limits")', value)  # fmt: skip
    return float(value)


def check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        fail(name, "true or false", value)
    return value


def check_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        fail(name, f"one of {', '.join(choices)}", value)
    return value


def check_nested_keys(data: Any, known: set[str], where: str) -> None:
    """Like `check_keys` for a nested table (`[sim.noise]`): the error names `where.key`."""
    if not isinstance(data, dict):
        fail(where, "a table of settings", data)
    unknown = sorted(set(data) - known)
    if unknown:
        raise FieldError(f"{where}.{shown_names(unknown[:1])}",
                         f"unknown key; accepted: {', '.join(sorted(known))}")  # fmt: skip


def setting(default: Any, doc: str, unit: str = "", source: str = "", accepted: Any = None,
            factory: Any = None):  # fmt: skip
    """A dataclass field with the metadata the config reference reads (docs/config.md,
    `study.config_reference`): what it is, its unit, where its default comes from ("study": the
    study's code; "paper": its text; "follow-ups": the authors' later studies; "calibrated":
    `make calibrate`; "ours": the project's reading or choice) and, for a choice, the accepted
    values. `factory` instead of `default` for a mutable default."""
    meta = {"doc": doc, "unit": unit, "source": source}
    if accepted is not None:
        meta["accepted"] = accepted
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


@dataclass(frozen=True)
class SensorNoise:
    """The real Thymios' sensor noise (docs/model.md "Reality gap"),
    applied to the 9 raw readings in this order: additive Gaussian (sigma), 8-bit quantisation
    round(v / R * 255) R / 255 over R = sensor_range, 2 pi, field_max, then per-quadrant dropout
    (reads sensor_range and 0 rad). None for a sigma takes the profile's."""

    profile: str = setting("simulation", "the sigmas: the follow-ups' simulation's or the ones "
                           "they measured on the real robots", "", "follow-ups",
                           tuple(NOISE_PROFILES))  # fmt: skip
    distance_sigma: float | None = setting(None, "σ of the distance readings; None: the "
                                           "profile's", "m", "follow-ups")  # fmt: skip
    heading_sigma: float | None = setting(None, "σ of the relative headings; None: the "
                                          "profile's", "rad", "follow-ups")  # fmt: skip
    field_sigma: float | None = setting(None, "σ of the field reading; None: the profile's",
                                        "field units", "follow-ups")  # fmt: skip
    quantise: bool = setting(True, "readings rounded to 8 bits over their ranges", "",
                             "follow-ups")  # fmt: skip
    dropout: float = setting(DROPOUT, "probability that a quadrant's reading is lost, per "
                             "period", "", "follow-ups (measured)")  # fmt: skip

    def __post_init__(self) -> None:
        check_choice("noise.profile", self.profile, tuple(NOISE_PROFILES))
        for name in ("distance_sigma", "heading_sigma", "field_sigma"):
            if getattr(self, name) is not None:
                check_non_negative(f"noise.{name}", getattr(self, name))
        check_bool("noise.quantise", self.quantise)
        if not (is_number(self.dropout) and 0 <= self.dropout <= 1):
            fail("noise.dropout", "a probability in [0, 1]", self.dropout)

    @property
    def sigmas(self) -> tuple[float, float, float]:
        """(distance m, heading rad, field) sigmas, the overrides applied."""
        base = NOISE_PROFILES[self.profile]
        given = (self.distance_sigma, self.heading_sigma, self.field_sigma)
        return tuple(float(b if g is None else g) for b, g in zip(base, given, strict=True))

    @classmethod
    def from_dict(cls, data: Any, where: str = "noise") -> SensorNoise:
        check_nested_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        return cls(**data)


@dataclass(frozen=True)
class RobotFailures:
    """Robot failures (docs/model.md "Reality gap"): a failed robot `stop`s (motors dead, still
    an obstacle and seen), goes `dark` (moves, but no other robot senses it) or goes `blind`
    (its four quadrants read empty; its field reading stays). Which robots and when come from
    the noise stream (`noise.failure_periods`): the round(fraction N) robots of a swarm drawn
    fail at `time`, and/or each robot fails at an exponential time of rate `hazard`."""

    mode: str = setting("stop", "what a failed robot does: stop (still an obstacle), go dark "
                        "(unseen) or go blind (its quadrants read empty)", "", "ours",
                        FAILURE_MODES)  # fmt: skip
    fraction: float = setting(0.0, "the share of the robots that fail at `time`", "", "ours")
    time: float = setting(0.0, "when `fraction` fails, from the spawn", "s", "ours")
    hazard: float = setting(0.0, "each robot fails at an exponential time of this rate", "1/s",
                            "ours")  # fmt: skip
    count_failed: bool = setting(True, "failed robots count in the fitness; false: the working "
                                 "robots only", "", "ours")  # fmt: skip

    def __post_init__(self) -> None:
        check_choice("failures.mode", self.mode, FAILURE_MODES)
        if not (is_number(self.fraction) and 0 <= self.fraction <= 1):
            fail("failures.fraction", "a fraction in [0, 1]", self.fraction)
        check_non_negative("failures.time", self.time)
        check_non_negative("failures.hazard", self.hazard)
        check_bool("failures.count_failed", self.count_failed)
        if self.fraction == 0 and self.hazard == 0:
            fail("failures.fraction", "a fraction > 0 or a hazard > 0 (else unset failures)",
                 self.fraction)  # fmt: skip

    @classmethod
    def from_dict(cls, data: Any, where: str = "failures") -> RobotFailures:
        check_nested_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        values = dict(data)
        for name in ("fraction", "time", "hazard"):  # TOML writes 1 for 1.0
            if is_int(values.get(name)):
                values[name] = float(values[name])
        return cls(**values)


@dataclass(frozen=True)
class GeneBlock:
    """A named block of a controller's genome: `shape` genes in row-major order, and the range
    [low, high] its genes are meant to stay in (None: whatever the optimiser's bounds say)."""

    name: str
    shape: tuple[int, ...]
    low: float | None = None
    high: float | None = None

    @property
    def size(self) -> int:
        return math.prod(self.shape)


@dataclass(frozen=True)
class ControllerLayout:
    """What one controller (one group's) takes from outside (docs/controllers.md): its genome
    as named blocks, in gene order, and its fixed (not evolved) array of `fixed_shape` float32:
    the reservoir of "original" / "paper", drawn once per run (fixed_per = "run",
    `sim.seeds.reservoir`); the Hebbian network's starting weights, drawn per candidate
    ("candidate", `sim.seeds.start_weights`, N(0, fixed_sd^2)); none for "mlp" (shape (0,),
    fixed_per None). A plug-in's fixed array is drawn by the same rules."""

    blocks: tuple[GeneBlock, ...]
    fixed_shape: tuple[int, ...] = (0,)
    fixed_per: str | None = None
    fixed_sd: float = 1.0  # fixed_per = "candidate": the array is N(0, fixed_sd^2)

    @property
    def n_genes(self) -> int:
        return sum(b.size for b in self.blocks)

    @property
    def fixed_size(self) -> int:
        return math.prod(self.fixed_shape)

    def describe(self) -> str:
        """The blocks in words: "w_out (2, 9)" or "A (180) + B (180) + ..."."""
        return " + ".join(f"{b.name} {b.shape}" for b in self.blocks)


def plugin_class(spec: str, field: str = "controller"):
    """The class a plug-in string "package.module:Class" names, imported as the driver and
    every cluster worker import it (the module must be importable where it runs); a
    FieldError naming `field` when it is not such a string, fails to import or lacks the class."""
    import importlib

    if not isinstance(spec, str) or spec.count(":") != 1 or not all(spec.split(":")):
        fail(field, "a built-in name or a plug-in 'package.module:Class'", spec)
    module, name = spec.split(":")
    try:
        mod = importlib.import_module(module)
    except Exception as exc:  # any error of the user's module is its one line here
        raise FieldError(field, f"plug-in module {module!r} failed to import "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
                         ) from None  # fmt: skip
    cls = getattr(mod, name, None)
    if cls is None:
        raise FieldError(field, f"plug-in module {module!r} has no {name!r}")
    return cls


def _options(cfg_options: tuple, known: dict[str, Any], where: str) -> dict[str, Any]:
    """A built-in controller's options: its defaults updated by controller_options, whose keys
    must be among `known`."""
    given = dict(cfg_options)
    unknown = sorted(set(given) - set(known))
    if unknown:
        accepted = ", ".join(sorted(known)) or "none"
        raise FieldError(
            f"controller_options.{unknown[0]}",
            f"unknown key for controller = {where!r}; accepted: {accepted}",
        )
    return {**known, **given}


def controller_layout(controller: str, options: tuple = (), n_inputs: int = 9) -> ControllerLayout:
    """The layout of a controller by its name (`CONTROLLERS`) or plug-in string, with its
    controller_options as (key, value) pairs; FieldErrors name the bad option."""
    if controller in RESERVOIRS:
        _options(options, {}, controller)
        one = (N_HIDDEN, N_INPUTS) if controller == "original" else (2, N_HIDDEN, N_INPUTS)
        return ControllerLayout((GeneBlock("w_out", (N_OUTPUTS, N_HIDDEN)),), one, "run")
    if controller == "mlp":
        o = mlp_options(options)
        blocks, width = [], n_inputs
        for k, out in enumerate((*o["hidden"], N_OUTPUTS)):
            blocks.append(GeneBlock(f"w{k}", (out, width)))
            if o["bias"]:
                blocks.append(GeneBlock(f"b{k}", (out,)))
            width = out
        return ControllerLayout(tuple(blocks))
    if controller == "hebbian":
        o = hebbian_options(options)
        rule = tuple(GeneBlock(n, (HEBBIAN_SYNAPSES,)) for n in "ABCD")
        return ControllerLayout(rule, (HEBBIAN_SYNAPSES,), "candidate", o["init_sigma"])
    cls = plugin_class(controller)
    layout = getattr(cls, "layout", None)
    if not isinstance(cls, type) or not callable(layout):
        fail("controller", "a plug-in class with a `layout(options)` classmethod "
             "(taichi_swarm.sim.controllers.Controller)", controller)  # fmt: skip
    out = layout(dict(options))
    if not isinstance(out, ControllerLayout):
        fail("controller", f"{controller}.layout(options) to return a ControllerLayout", out)
    return out


def mlp_options(options: tuple) -> dict[str, Any]:
    """The "mlp" controller's settings: hidden (units per hidden layer, a list of 0 to
    MLP_MAX_LAYERS sizes in 1 .. MLP_MAX_WIDTH), activation (MLP_ACTIVATIONS, every hidden
    layer) and bias; outputs a = sigmoid(W h + b), as the reservoirs."""
    o = _options(options, {"hidden": (N_HIDDEN,), "activation": "tanh", "bias": True}, "mlp")
    h = o["hidden"]
    if (not isinstance(h, tuple | list) or len(h) > MLP_MAX_LAYERS
            or not all(is_int(k) and 1 <= k <= MLP_MAX_WIDTH for k in h)):  # fmt: skip
        fail("controller_options.hidden", f"a list of at most {MLP_MAX_LAYERS} layer sizes, "
             f"each 1 to {MLP_MAX_WIDTH} (MLP_MAX_WIDTH)", h)  # fmt: skip
    o["hidden"] = tuple(int(k) for k in h)
    check_choice("controller_options.activation", o["activation"], MLP_ACTIVATIONS)
    check_bool("controller_options.bias", o["bias"])
    return o


def hebbian_options(options: tuple) -> dict[str, Any]:
    """The "hebbian" controller's settings (docs/controllers.md "hebbian"): eta, the learning rate
    (0.1), init_sigma, the sd of the starting weights (0.1), and the command's scales speed (0.1 m/s
    per unit of o0, which may be negative) and turn (0.6283 rad/s per unit of o1)."""
    o = _options(options, {"eta": 0.1, "init_sigma": 0.1, "speed": 0.1, "turn": 0.6283},
                 "hebbian")  # fmt: skip
    for name in ("eta", "init_sigma", "speed", "turn"):
        if is_int(o[name]):
            o[name] = float(o[name])
        check_non_negative(f"controller_options.{name}", o[name])
    return o


def frozen_options(value: Any) -> tuple:
    """controller_options as sorted (key, value) pairs, lists as tuples (hashable, comparable)."""
    if isinstance(value, tuple) and all(isinstance(p, tuple) and len(p) == 2 for p in value):
        value = dict(value)
    if not isinstance(value, dict) or not all(isinstance(k, str) for k in value):
        fail("controller_options", "a table of the controller's settings", value)
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in value.items()))


def check_task(value: Any) -> tuple:
    """SimConfig.task as sorted (name, weight) pairs from one term's name or a {name: weight}
    table (TOML [sim.task]); names from TASK_TERMS or a plug-in "package.module:function" (a
    `@ti.func`, imported here so that a bad one is one line at the config); () is the default,
    the field alone with weight 1."""
    if isinstance(value, str):
        value = {value: 1.0}
    if isinstance(value, tuple) and all(isinstance(x, tuple) and len(x) == 2 for x in value):
        value = dict(value)
    accepted = (f"a term's name or a table {{name = weight}} of names from "
                f"{', '.join(TASK_TERMS)} or plug-ins 'package.module:function'")  # fmt: skip
    if not isinstance(value, dict) or not value:
        fail("task", accepted, value)
    out = []
    for name, weight in value.items():
        if not isinstance(name, str) or (name not in TASK_TERMS and ":" not in name):
            fail("task", accepted, name)
        if not is_number(weight):
            fail(f"task.{name}", "a finite number (the term's weight)", weight)
        if name not in TASK_TERMS and not getattr(
            plugin_class(name, field="task"), "_is_taichi_function", False
        ):
            fail("task", "a plug-in Taichi function (@ti.func) of one RobotView returning a "
                 "float", name)  # fmt: skip
        out.append((name, float(weight)))
    out = tuple(sorted(out))
    return () if out == (("field", 1.0),) else out


def describe_task(task: tuple) -> str:
    """SimConfig.task in words: "field" (the default) or "0.5 field + -0.1 dispersion"."""
    return " + ".join(f"{w:g} {name}" for name, w in task) if task else "field"


@dataclass(frozen=True)
class SimConfig:
    """The model of docs/model.md §1–4. Lengths in m, times in s, angles in rad.

    Defaults are the study's code (docs/model.md "Readings where the spec is silent" lists where
    that differs from its paper).
    """

    # World (docs/model.md "World and fields")
    arena_size: float = setting(10.0, "L: the arena is the square [0, L)²", "m", "study")
    walls: bool = setting(
        False,
        "clamp the robots' centres into [r, L − r]² after each substep's collision passes",
        "",
        "study",
    )
    landscape: str = setting("circle", "the field G", "", "study; the follow-ups' maps", LANDSCAPES)
    map_file: str | None = setting(
        None,
        'the map of landscape = "map": a 2-D .npy array or a grayscale .png, values 0 … 255, '
        "one picture of the arena seen from above (column 0 at x = 0, row 0 where map_origin "
        "says), any shape, stretched over [0, L)²; resampled by nearest cell: grid cell (i, j) "
        "reads the map cell that holds its centre (docs/model.md §1)",
        "path",
        "ours",
    )
    map_origin: str = setting(
        "upper",
        'where row 0 of map_file and switch_map_file lies: "upper", the top edge (y = L), as '
        'an image viewer or imshow(arr) shows the array; "lower", y = 0 (row = y cell: the '
        'authors\' arrays, imshow(arr, origin="lower"))',
        "",
        "ours",
        MAP_ORIGINS,
    )
    cell_size: float = setting(0.04, "side of a cell of the field grid", "m", "study")
    field_max: float = setting(
        255.0, "G_max, the field's peak and the fitness's unit", "field units", "study"
    )
    bimodal_centres: tuple[tuple[float, float], ...] = setting(
        ((0.3, 0.5), (0.7, 0.5)), 'the two peaks of landscape = "bimodal"', "fractions of L", "ours"
    )
    bimodal_peaks: tuple[float, ...] = setting(
        (255.0, 153.0), "their heights", "field units", "ours"
    )
    # Robot (docs/model.md "Robot")
    n_robots: int = setting(14, "N, robots per swarm", "", "study", f"1 … {MAX_ROBOTS}")
    robot_radius: float = setting(0.055, "r, the disc's radius", "m", "study (Thymio II)")
    max_speed: float = setting(0.1, "commanded forward speed v = max_speed · a₀", "m/s", "study")
    max_turn_rate: float = setting(
        0.6283, "commanded turn rate ω = max_turn_rate · (2a₁ − 1)", "rad/s", "study"
    )
    speed_offset: float = setting(
        0.025, "the study's constant forward offset on both wheels", "m/s", "study"
    )
    wheel_base: float = setting(
        0.085, "distance between the wheels, for the wheel speeds", "m", "study"
    )
    max_wheel_speed: float = setting(
        0.147,
        "each wheel's speed is clipped to ± this (7 rad/s on a 0.021 m wheel)",
        "m/s",
        "study",
    )
    # Time (docs/model.md "Robot")
    dt: float = setting(0.05, "physics substep", "s", "study")
    control_period: float = setting(
        0.1, "controller period, an integer multiple of dt", "s", "study"
    )
    duration: float = setting(
        STUDY_DURATION, "one evaluation; T = round(duration / control_period) periods", "s", "study"
    )
    collision_iterations: int = setting(4, "Jacobi collision passes per substep", "", "study")
    # Sensing and recording (docs/model.md "Sensing")
    sensor_range: float = setting(
        2.0, "a robot senses the others within this distance", "m", "study"
    )
    collision_margin: float = setting(
        0.01,
        "a pair counts as colliding when its centres are closer than 2r + margin",
        "m",
        "study",
    )
    order_neighbours: str = setting(
        "all",
        "the order Φ over every robot closer than "
        "order_radius (the study's code), or over the ≤ 4 sensed "
        'neighbours ("perceived": the paper\'s text)',
        "",
        "study; paper",
        ORDER_NEIGHBOURS,
    )
    order_radius: float = setting(2.0, "the radius of Φ's neighbourhood", "m", "study")
    # Drive mechanisms, off by default (docs/model.md "Mechanisms"): the study's PhysX robots
    # moved less effectively than commanded. runs/paper.toml sets them.
    wheel_efficiency: float = setting(
        1.0,
        "η: the fraction of each (clipped) wheel speed realised on the ground",
        "",
        "calibrated: 0.6 in the presets",
    )
    body_wheel_base: float | None = setting(
        None,
        "the wheel base that turns the body; None: wheel_base",
        "m",
        "calibrated: 0.095 (the Thymio model's) in the presets",
    )
    heading_noise: float = setting(
        0.0, "heading random walk: σ √dt z per substep", "rad/√s", "ours (a calibration candidate)"
    )
    contact_friction: float = setting(
        0.0,
        "μ: a robot touching another (centres closer than "
        "2r + collision_margin at the substep's start) realises "
        "only 1 − μ of its forward motion",
        "",
        "calibrated: 0.8 in the presets",
    )
    # The real Thymios (docs/model.md "Reality gap"): wheel speeds drive_scale (v + speed_offset
    # -+ turn_gain omega wheel_base / 2), before the clip
    drive_scale: float = setting(
        1.0,
        "the real robots' wheel-speed scale (the CrazyThymio scripts: 0.2 or 0.25)",
        "",
        "follow-ups",
    )
    turn_gain: float = setting(1.0, "the real robots' turn gain (2.75 or 2)", "", "follow-ups")
    noise: SensorNoise | None = setting(
        None,
        "[sim.noise]: the real robots' sensor noise; None: exact readings",
        "table",
        "follow-ups",
    )
    failures: RobotFailures | None = setting(
        None,
        "[sim.failures]: robots that stop, go dark or go blind; None: none fails",
        "table",
        "ours",
    )
    # Controller (docs/controllers.md)
    controller: str = setting(
        "original",
        'the controller: a built-in or a plug-in "package.module:Class"',
        "",
        "study (original); paper; follow-ups (hebbian); ours (mlp)",
        CONTROLLERS,
    )
    controller_options: tuple = setting(
        (),
        "[sim.controller_options]: the controller's own "
        "settings (mlp: hidden, activation, bias; hebbian: eta, "
        "init_sigma, speed, turn; a plug-in's); none for the "
        "reservoirs",
        "table",
        "ours",
    )
    # The fitness (docs/controllers.md "Adding a task"): stored as sorted (name, weight) pairs
    task: tuple = setting(
        (),
        "the fitness: one term's name, or [sim.task] {name = weight} "
        '(built in: TASK_TERMS; a plug-in "package.module:function"); () '
        "the study's field alone",
        "table",
        "study (field); ours",
    )
    # Heterogeneous swarms (docs/model.md "Heterogeneous swarms")
    groups: tuple[int, ...] | None = setting(
        None,
        "robots 0 … groups[0] − 1 form group 0, "
        "and so on, each with its own genome part and "
        "reservoir; sizes may be 0 and add up to n_robots; "
        "None: one controller",
        "robots",
        "follow-ups",
    )
    group_policy: str = setting(
        "index",
        "how a robot picks its controller: its group's, or "
        '"adaptive" (two groups: by its field band)',
        "",
        "follow-ups",
        GROUP_POLICIES,
    )
    adaptive_table: str = setting(
        "sim",
        "the adaptive policy's P_k: the simulation's (1, .75, "
        ".75, .5, .5) or the real robots' (0, .25, .5, .75, .75)",
        "",
        "follow-ups",
        tuple(ADAPTIVE_TABLES),
    )
    adaptive_probabilities: tuple[float, ...] | None = setting(
        None, "explicit P_k in [0, 1]; None: adaptive_table's", "", "ours"
    )
    adaptive_thresholds: tuple[float, ...] = setting(
        ADAPTIVE_THRESHOLDS,
        "T_k, descending: controller 0 with probability P_k of the first band with T_k ≤ G",
        "field units",
        "follow-ups",
    )
    adaptive_interval: float | None = setting(
        None,
        "time between re-draws (the real robots: 0.25); None: every control period",
        "s",
        "follow-ups",
    )
    reservoir_scale: float | None = setting(
        None, "reservoir weights ~ U(−s, s); None: 1 (original), 2 (paper)", "", "study; paper"
    )
    # Implementation (does not change results, only speed)
    neighbour_search: str = setting(
        "auto",
        f'how robots find their neighbours; "auto": the grid above {GRID_THRESHOLD} robots',
        "",
        "ours",
        NEIGHBOUR_SEARCHES,
    )
    # Spawn (docs/model.md "Spawns")
    spawn_distance: float = setting(
        0.4,
        "the spawn box's centre lies this fraction of L from the arena's centre",
        "fraction of L",
        "study",
    )
    spawn_box: float = setting(
        3.0, "the spawn box's side for 14 robots (scaled by √(N / 14))", "m", "study"
    )
    spawn_spacing: float = setting(0.4, "minimum distance between spawned robots", "m", "study")
    spawn_max_draws: int = setting(
        10_000, "draws per robot before spawning is an error", "", "ours"
    )
    spawn_rule: str = setting(
        "auto",
        'where the box centre may lie; "auto": the landscape\'s rule',
        "",
        "study (ring); follow-ups",
        SPAWN_RULES,
    )
    spawn_box_rule: str = setting(
        "scaled",
        "the box's side: spawn_box √(N / 14), or L / 10 (the follow-ups')",
        "",
        "study; follow-ups",
        SPAWN_BOX_RULES,
    )
    # Changing fields (docs/model.md "Changing fields"), off by default; times from the spawn
    switch_landscape: str | None = setting(
        None,
        "a landscape that replaces `landscape` at switch_time; None: no switch",
        "",
        "follow-ups",
        LANDSCAPES,
    )
    switch_map_file: str | None = setting(
        None, 'its map, for switch_landscape = "map"', "path", "ours"
    )
    switch_time: float = setting(
        300.0, "the switch takes the first period starting at or after it", "s", "follow-ups"
    )
    field_motion: str = setting(
        "none", "the map translated along a path", "", "ours", FIELD_MOTIONS
    )
    field_speed: float = setting(0.01, "speed along the path", "m/s", "ours")
    field_heading: float = setting(0.0, "the direction the map moves in at t = 0", "rad", "ours")
    field_orbit: float = setting(
        5.0, 'radius of the "circle" path (counter-clockwise)', "m", "ours"
    )
    # Behaviour measures (docs/model.md "Behaviour measures"): computed only when a run asks
    measure_definitions: str = setting(
        "corrected",
        "the measures' definitions: corrected, or the follow-ups' code as written",
        "",
        "follow-ups",
        MEASURE_DEFINITIONS,
    )

    def __post_init__(self) -> None:
        # TOML gives lists; keep the frozen value hashable and comparable.
        object.__setattr__(self, "bimodal_centres", tuple(tuple(c) for c in self.bimodal_centres))
        object.__setattr__(self, "bimodal_peaks", tuple(self.bimodal_peaks))
        for name in ("groups", "adaptive_probabilities", "adaptive_thresholds"):
            if isinstance(getattr(self, name), list):
                object.__setattr__(self, name, tuple(getattr(self, name)))
        object.__setattr__(self, "controller_options", frozen_options(self.controller_options))
        if self.task != ():
            object.__setattr__(self, "task", check_task(self.task))
        if isinstance(self.noise, dict):
            object.__setattr__(self, "noise", SensorNoise.from_dict(self.noise))
        if isinstance(self.failures, dict):
            object.__setattr__(self, "failures", RobotFailures.from_dict(self.failures))
        if self.noise is not None and not isinstance(self.noise, SensorNoise):
            fail("noise", "a table of sensor-noise settings, or unset", self.noise)
        if self.failures is not None and not isinstance(self.failures, RobotFailures):
            fail("failures", "a table of failure settings, or unset", self.failures)
        for name in (
            "arena_size", "cell_size", "field_max", "robot_radius", "max_speed", "wheel_base",
            "max_wheel_speed", "dt", "control_period", "duration", "sensor_range",
            "spawn_box",
        ):  # fmt: skip
            check_positive(name, getattr(self, name))
        for name in (
            "max_turn_rate", "speed_offset", "collision_margin", "spawn_distance",
            "spawn_spacing",
        ):  # fmt: skip
            check_non_negative(name, getattr(self, name))
        check_int("n_robots", self.n_robots)
        if self.n_robots > MAX_ROBOTS:
            fail("n_robots", f"at most {MAX_ROBOTS} robots (MAX_ROBOTS, docs/model.md)",
                 self.n_robots)  # fmt: skip
        check_int("collision_iterations", self.collision_iterations, minimum=0)
        check_int("spawn_max_draws", self.spawn_max_draws)
        check_bool("walls", self.walls)
        check_choice("landscape", self.landscape, LANDSCAPES)
        if self.landscape == "map":
            if not isinstance(self.map_file, str) or not self.map_file:
                fail("map_file", "a path to a .npy or .png file (landscape = 'map')", self.map_file)
            if Path(self.map_file).suffix.lower() not in (".npy", ".png"):
                fail("map_file", "a file ending in .npy or .png", self.map_file)
        elif self.map_file is not None:
            fail("map_file", "unset unless landscape = 'map'", self.map_file)
        check_choice("map_origin", self.map_origin, MAP_ORIGINS)
        check_choice("spawn_rule", self.spawn_rule, SPAWN_RULES)
        check_choice("spawn_box_rule", self.spawn_box_rule, SPAWN_BOX_RULES)
        if self.switch_landscape is not None:
            check_choice("switch_landscape", self.switch_landscape, LANDSCAPES)
        if self.switch_landscape == "map":
            if not isinstance(self.switch_map_file, str) or not self.switch_map_file:
                fail("switch_map_file", "a path to a .npy or .png file (switch_landscape = "
                     "'map')", self.switch_map_file)  # fmt: skip
            if Path(self.switch_map_file).suffix.lower() not in (".npy", ".png"):
                fail("switch_map_file", "a file ending in .npy or .png", self.switch_map_file)
        elif self.switch_map_file is not None:
            fail("switch_map_file", "unset unless switch_landscape = 'map'", self.switch_map_file)
        check_non_negative("switch_time", self.switch_time)
        check_choice("field_motion", self.field_motion, FIELD_MOTIONS)
        check_non_negative("field_speed", self.field_speed)
        if not is_number(self.field_heading):
            fail("field_heading", "a finite number (rad)", self.field_heading)
        check_positive("field_orbit", self.field_orbit)
        if not isinstance(self.controller, str) or (
            self.controller not in CONTROLLERS and ":" not in self.controller
        ):
            fail("controller", f"one of {', '.join(CONTROLLERS)} or a plug-in "
                 "'package.module:Class'", self.controller)  # fmt: skip
        object.__setattr__(
            self, "_layout", controller_layout(self.controller, self.controller_options)
        )
        if self.groups is not None:
            g = self.groups
            if not isinstance(g, tuple) or len(g) < 2 or not all(is_int(k) and k >= 0 for k in g):
                fail("groups", "a list of two or more group sizes >= 0, or unset", self.groups)
            if len(g) > MAX_GROUPS:
                fail("groups", f"at most MAX_GROUPS = {MAX_GROUPS} groups", self.groups)
            if sum(g) != self.n_robots:
                fail("groups", f"sizes that add up to n_robots = {self.n_robots}", self.groups)
        check_choice("group_policy", self.group_policy, GROUP_POLICIES)
        self._check_adaptive()
        if self.reservoir_scale is not None:
            check_positive("reservoir_scale", self.reservoir_scale)
        check_choice("neighbour_search", self.neighbour_search, NEIGHBOUR_SEARCHES)
        check_choice("order_neighbours", self.order_neighbours, ORDER_NEIGHBOURS)
        check_choice("measure_definitions", self.measure_definitions, MEASURE_DEFINITIONS)
        check_positive("order_radius", self.order_radius)
        check_positive("wheel_efficiency", self.wheel_efficiency)
        if self.body_wheel_base is not None:
            check_positive("body_wheel_base", self.body_wheel_base)
        check_non_negative("heading_noise", self.heading_noise)
        check_positive("drive_scale", self.drive_scale)
        check_non_negative("turn_gain", self.turn_gain)
        if not (is_number(self.contact_friction) and 0 <= self.contact_friction < 1):
            fail("contact_friction", "a number in [0, 1)", self.contact_friction)
        if len(self.bimodal_centres) != len(self.bimodal_peaks) or not all(
            len(c) == 2 for c in self.bimodal_centres
        ):
            fail(
                "bimodal_centres",
                "one (x, y) pair per entry of bimodal_peaks",
                self.bimodal_centres,
            )
        ratio = self.control_period / self.dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            fail("control_period", f"an integer multiple of dt = {self.dt}", self.control_period)
        if self.n_periods < 1:
            fail(
                "duration", f"at least one control period ({self.control_period} s)", self.duration
            )
        check_duration("duration", self.duration)
        if self.duration / self.dt > MAX_SUBSTEPS * (1 + 1e-9):
            fail("dt", f"at least duration / MAX_SUBSTEPS = {self.duration / MAX_SUBSTEPS:.3g} s "
                 f"(at most {MAX_SUBSTEPS} physics substeps per evaluation; docs/model.md "
                 '"Limits")', self.dt)  # fmt: skip
        if 2 * self.robot_radius >= self.arena_size:
            fail(
                "robot_radius",
                f"less than arena_size / 2 = {self.arena_size / 2}",
                self.robot_radius,
            )

    def unreached_times(self) -> dict[str, float]:
        """The times of events that no control period of one evaluation (`duration`) reaches:
        "switch_time" of a field switch, "failures.time" of failing `fraction`. A Simulator
        may run past `duration`, so the config allows them; an evolution or a re-test, which
        evaluates exactly `duration`, refuses them (the event would silently never happen)."""
        out = {}
        if self.switch_landscape is not None and self.switch_period >= self.n_periods:
            out["switch_time"] = self.switch_time
        f = self.failures
        if f is not None and f.fraction > 0:
            if math.ceil(f.time / self.control_period - 1e-9) >= self.n_periods:
                out["failures.time"] = f.time
        return out

    def _check_adaptive(self) -> None:
        """The adaptive_* fields: set only with group_policy = "adaptive", and then valid."""
        if self.group_policy != "adaptive":
            for name, default in (("adaptive_table", "sim"), ("adaptive_probabilities", None),
                                  ("adaptive_thresholds", ADAPTIVE_THRESHOLDS),
                                  ("adaptive_interval", None)):  # fmt: skip
                if getattr(self, name) != default:
                    fail(name, "unset unless group_policy = 'adaptive'", getattr(self, name))
            return
        if self.groups is None or len(self.groups) != 2:
            fail("groups", "two groups (their controllers) for group_policy = 'adaptive'",
                 self.groups)  # fmt: skip
        check_choice("adaptive_table", self.adaptive_table, tuple(ADAPTIVE_TABLES))
        t = self.adaptive_thresholds
        if (not isinstance(t, tuple) or not 1 <= len(t) <= MAX_BANDS
                or not all(is_number(v) for v in t)
                or any(a <= b for a, b in zip(t, t[1:], strict=False))):  # fmt: skip
            fail("adaptive_thresholds", f"1 to {MAX_BANDS} field values, strictly descending", t)
        probs = self.adaptive_probabilities
        if probs is None:
            if len(t) != len(ADAPTIVE_TABLES[self.adaptive_table]):
                fail("adaptive_probabilities", f"one per threshold ({len(t)}), as the table "
                     f"{self.adaptive_table!r} has {len(ADAPTIVE_TABLES[self.adaptive_table])}",
                     probs)  # fmt: skip
        elif (not isinstance(probs, tuple) or len(probs) != len(t)
                or not all(is_number(v) and 0 <= v <= 1 for v in probs)):  # fmt: skip
            fail("adaptive_probabilities", f"{len(t)} numbers in [0, 1], one per threshold", probs)
        if self.adaptive_interval is not None:
            check_positive("adaptive_interval", self.adaptive_interval)
            ratio = self.adaptive_interval / self.control_period
            frac = Fraction(ratio).limit_denominator(1000)
            if ratio < 1 - 1e-9 or abs(frac - ratio) > 1e-9 * ratio:
                fail("adaptive_interval", f"a time >= control_period = {self.control_period} s, "
                     "a ratio of integers (<= 1000) of it", self.adaptive_interval)  # fmt: skip

    # Derived quantities -------------------------------------------------------------------
    @property
    def substeps(self) -> int:
        """Physics substeps per controller period (2 by default)."""
        return int(round(self.control_period / self.dt))

    @property
    def n_periods(self) -> int:
        """T, the controller periods of one evaluation (6000 by default)."""
        return int(round(self.duration / self.control_period))

    @property
    def n_cells(self) -> int:
        """Field grid cells per side: ceil(L / cell_size), the last cell may be partial."""
        return int(math.ceil(self.arena_size / self.cell_size - 1e-9))

    @property
    def spawn_box_side(self) -> float:
        """w = spawn_box * sqrt(N / 14), or L / 10 with spawn_box_rule = "arena_tenth", in m."""
        if self.spawn_box_rule == "arena_tenth":
            return self.arena_size / 10.0
        return self.spawn_box * math.sqrt(self.n_robots / 14.0)

    @property
    def spawn_centre_rule(self) -> str:
        """The spawn rule in force: spawn_rule, or the landscape's for "auto"."""
        return AUTO_SPAWN_RULE[self.landscape] if self.spawn_rule == "auto" else self.spawn_rule

    @property
    def switch_period(self) -> int:
        """The first period that senses the switched field: ceil(switch_time / period)."""
        return int(math.ceil(self.switch_time / self.control_period - 1e-9))

    @property
    def field_changes(self) -> bool:
        """Whether the field changes in time (a switch or a motion)."""
        return self.switch_landscape is not None or self.field_motion != "none"

    @property
    def turning_wheel_base(self) -> float:
        """The wheel base (m) that turns the body: body_wheel_base, else wheel_base."""
        return self.wheel_base if self.body_wheel_base is None else float(self.body_wheel_base)

    @property
    def uses_grid(self) -> bool:
        """Whether sensing and collisions use the uniform grid (neighbour_search resolved)."""
        if self.neighbour_search == "auto":
            return self.n_robots > GRID_THRESHOLD
        return self.neighbour_search == "grid"

    @property
    def reservoir_range(self) -> float:
        """Half-width of the uniform reservoir distribution."""
        if self.reservoir_scale is not None:
            return float(self.reservoir_scale)
        return 1.0 if self.controller == "original" else 2.0

    @property
    def n_controllers(self) -> int:
        """Controllers per swarm: one per group (1 for a homogeneous swarm)."""
        return 1 if self.groups is None else len(self.groups)

    @property
    def layout(self) -> ControllerLayout:
        """One controller's genome blocks and fixed array (`controller_layout`)."""
        return self._layout

    @property
    def genome_size(self) -> int:
        """Genes per candidate: the layout's genes (W_out's 18 for the reservoirs) per
        controller, group 0's first."""
        return self.layout.n_genes * self.n_controllers

    @property
    def reservoir_shape(self) -> tuple[int, ...]:
        """The fixed array of a candidate: the layout's (9, 9) for "original", (2, 9, 9) for
        "paper", (180,) starting weights for "hebbian", (0,) for "mlp"; with groups (G,) +
        that, one per group."""
        one = self.layout.fixed_shape
        return one if self.groups is None else (len(self.groups), *one)

    @property
    def adaptive_p(self) -> tuple[float, ...]:
        """P_k of the adaptive controller: adaptive_probabilities, else adaptive_table's."""
        if self.adaptive_probabilities is not None:
            return tuple(float(v) for v in self.adaptive_probabilities)
        return ADAPTIVE_TABLES[self.adaptive_table]

    @property
    def adaptive_ratio(self) -> tuple[int, int]:
        """The re-draw interval as (num, den) control periods, num / den >= 1: a robot re-draws
        at period t when floor(t den / num) changes (and at t = 0)."""
        if self.adaptive_interval is None:
            return 1, 1
        frac = Fraction(self.adaptive_interval / self.control_period).limit_denominator(1000)
        return frac.numerator, frac.denominator

    # Serialisation ------------------------------------------------------------------------
    def replace(self, **changes: Any) -> SimConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON/TOML-friendly values (tuples become lists)."""
        out = dataclasses.asdict(self)
        for name in ("groups", "adaptive_probabilities", "adaptive_thresholds"):
            if getattr(self, name) is not None:
                out[name] = list(getattr(self, name))
        if self.controller_options:  # absent when empty: older run files' configs compare equal
            out["controller_options"] = {k: list(v) if isinstance(v, tuple) else v
                                         for k, v in self.controller_options}  # fmt: skip
        else:
            out.pop("controller_options", None)
        if self.task:  # absent when the field alone: older run files' configs compare equal
            out["task"] = dict(self.task)
        else:
            out.pop("task", None)
        out["bimodal_centres"] = [list(c) for c in self.bimodal_centres]
        out["bimodal_peaks"] = list(self.bimodal_peaks)
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "SimConfig") -> SimConfig:
        """Build from a mapping; unknown keys are an error that names them."""
        check_keys(data, {f.name for f in dataclasses.fields(cls)}, where)
        values = dict(data)
        for name in ("arena_size", "duration", "dt", "control_period", "switch_time",
                     "field_speed", "field_heading", "field_orbit"):  # fmt: skip
            # TOML writes 10 for 10.0; accept ints where a float is meant.
            if isinstance(values.get(name), int) and not isinstance(values.get(name), bool):
                values[name] = float(values[name])
        return cls(**values)

    @classmethod
    def from_toml(cls, path: str | Path, table: str | None = None) -> SimConfig:
        """Load from a TOML file, optionally from one table of it (e.g. "sim")."""
        data = load_toml(path)
        if table is not None:
            data = data.get(table, {})
        return cls.from_dict(data, where=f"{path}" + (f" [{table}]" if table else ""))


def check_keys(data: Any, known: set[str], where: str) -> None:
    """`data` must be a mapping with no key outside `known`; the error names the strays."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a table of settings, got {type(data).__name__}")
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(
            f"{where}: unknown key(s) {shown_names(unknown)}; accepted: {', '.join(sorted(known))}"
        )


FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
              (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
              (stat.S_ISSOCK, "a socket"))  # fmt: skip


def file_kind(path: str | Path) -> str | None:
    """None where `path` is a regular file (symlinks followed); else what stands there, in words:
    "missing", "a directory", "a FIFO", "a character device", ... . Every reader of a file asks
    this before it opens it: opening a FIFO blocks until something writes into it, and a device
    such as /dev/zero never ends."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return "missing"
    except OSError as exc:
        return f"unreadable ({(exc.strerror or str(exc)).lower()})"
    if stat.S_ISREG(mode):
        return None
    return next((what for test, what in FILE_KINDS if test(mode)), "not a regular file")


def check_file(name: str, path: str | Path, hint: str = "") -> Path:
    """`path` as a Path if it is a regular file; else a FieldError naming `name`: "name: no such
    file 'x'" or "name: 'x' is a FIFO, not a regular file" (then `hint`, e.g. what writes it)."""
    kind = file_kind(path)
    if kind == "missing":
        raise FieldError(name, f"no such file {str(path)!r}{hint}")
    if kind is not None:
        tail = "" if kind.startswith("unreadable") else ", not a regular file"
        raise FieldError(name, f"{str(path)!r} is {kind}{tail}{hint}")
    return Path(path)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file with one-line errors for a missing, malformed or special file."""
    path = check_file("config", path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config: {path} is not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise ValueError(f"config: {path} is not UTF-8 text, so not a TOML file (byte "
                         f"{exc.start} cannot be decoded)") from None  # fmt: skip
    except OSError as exc:
        raise ValueError(f"config: {path} cannot be read ({exc.strerror or exc})") from None
    if not data and str(path) not in _SAID_EMPTY:  # once, however many readers read it
        _SAID_EMPTY.add(str(path))
        warnings.warn(f"config: {path} holds no settings; the built-in defaults apply",
                      stacklevel=2)  # fmt: skip
    return data


_SAID_EMPTY: set[str] = set()


__all__ = [
    "SimConfig", "check_keys", "load_toml", "LANDSCAPES", "CONTROLLERS", "NEIGHBOUR_SEARCHES",
    "ORDER_NEIGHBOURS", "SPAWN_RULES", "AUTO_SPAWN_RULE", "SPAWN_BOX_RULES", "FIELD_MOTIONS",
    "MEASURE_DEFINITIONS", "SWARM_MEASURES", "TASK_TERMS", "check_task", "describe_task",
    "GENOME_SIZE", "STUDY_DURATION", "FieldError", "fail", "is_int", "is_number", "check_int",
    "check_positive", "check_non_negative", "check_bool", "check_choice", "MAX_ROBOTS",
    "SensorNoise", "RobotFailures", "NOISE_PROFILES", "DROPOUT", "FAILURE_MODES",
    "file_kind", "check_file", "shown", "shown_names", "check_duration", "MAX_DURATION",
    "MAX_SUBSTEPS",
    "MAX_GROUPS", "GROUP_POLICIES", "GeneBlock", "ControllerLayout", "controller_layout",
    "plugin_class", "RESERVOIRS", "MLP_ACTIVATIONS", "HEBBIAN_SYNAPSES", "ADAPTIVE_THRESHOLDS",
    "ADAPTIVE_TABLES", "MAX_BANDS", "MAP_ORIGINS",
]  # fmt: skip
