"""The task interface (docs/controllers.md "Adding a task"): what a fitness is made of.

A task is a weighted sum of terms, each sampled in every control period k at the state s_k,
where the study samples its field value (before the robots act):

    f_k = sum_t w_t T_t(k),    fitness = mean_k f_k    (sum_k f_k over a launch, as always)

- "field" (the default, weight 1, the study's fitness): the mean over the robots of
  G(p_i) / field_max; with `[sim.failures]` and count_failed = false, over the working robots.
- the swarm measures of `sim.measures` (measures.SWARM: alignment, cohesion, separation,
  n_groups, movement): their value in period k, as `Simulator.run(measures=True)` averages them.
- per-robot terms, averaged over the robots that count (as "field"): the built-in
  "dispersion", |p_i - c| m with c the swarm's centroid, and a user's own Taichi function
  named "package.module:function" in TOML. It takes one `RobotView` and returns a float.

A `Task` is a `@ti.data_oriented` object passed to both rollout kernels as a template argument,
as the controller is; `task_for` keeps one per configuration and process, so each compiles
once. The field-only task compiles the kernels' own field code, so the default is the study's
model bit for bit. A per-robot term's NumPy reference is optional: a function `fn(view) -> (S,
N)` on the Taichi function's `reference` attribute, with view a `ReferenceView` of arrays.

No `from __future__ import annotations` here: Taichi reads the annotations.
"""

from dataclasses import dataclass

import numpy as np
import taichi as ti

from ..config import N_INPUTS, SWARM_MEASURES, TASK_TERMS, FieldError, SimConfig, plugin_class

vec9 = ti.types.vector(N_INPUTS, ti.f32)


@ti.dataclass
class RobotView:
    """What a per-robot term sees of robot i in period k (units: m, rad; thread-local values).

    pos: p_i (vec2, m); heading: theta_i (rad, in [-pi, pi)); field: G(p_i) / field_max (the
    true value, as the fitness's field term uses); inputs: its 9 controller inputs
    (docs/model.md "Sensing": distance and relative heading of the nearest robot per quadrant,
    each in [-1, 1], then the field; sensor noise included); start: p_i(0), the position given
    to the last reset or `set_state` (m); centroid: the swarm's mean position (vec2, m); n: the
    number of robots; arena: the arena's side L (m)."""

    pos: ti.math.vec2
    heading: ti.f32
    field: ti.f32
    inputs: vec9
    start: ti.math.vec2
    centroid: ti.math.vec2
    n: ti.i32
    arena: ti.f32


@ti.func
def dispersion(r):
    """The built-in "dispersion" term: robot i's distance to the swarm's centroid, m."""
    d = r.pos - r.centroid
    return ti.sqrt(d.dot(d))


@dataclass(frozen=True)
class ReferenceView:
    """`RobotView` as NumPy arrays over a batch, for a term's `reference`: pos (S, N, 2),
    heading (S, N), field (S, N), inputs (S, N, 9), start (S, N, 2), centroid (S, 2), n, arena."""

    pos: np.ndarray
    heading: np.ndarray
    field: np.ndarray
    inputs: np.ndarray
    start: np.ndarray
    centroid: np.ndarray
    n: int
    arena: float


def _dispersion_np(view: ReferenceView) -> np.ndarray:
    return np.linalg.norm(view.pos - view.centroid[:, None, :], axis=-1)


dispersion.reference = _dispersion_np
BUILT_IN_TERMS = {"dispersion": dispersion}  # per-robot; "field" and the measures are swarm-wide


def term_function(spec: str):
    """The Taichi function of a per-robot term: the built-in "dispersion" or a user's
    "package.module:function" (`config.check_task` has checked it)."""
    return BUILT_IN_TERMS.get(spec) or plugin_class(spec, field="task")


@ti.data_oriented
class Task:
    """The compile-time form of a configuration's task (module docstring). Attributes:
    field_only (the kernels' own field code), w_field, swarm_weights (one per measures.SWARM),
    needs_measures (a measure term: the kernels compute the measures every period), robot_terms
    ((weight, Taichi function) pairs), has_robot."""

    def __init__(self, terms: tuple):
        weights = dict(terms) if terms else {"field": 1.0}
        self.terms = terms
        self.field_only = weights == {"field": 1.0}
        self.w_field = weights.get("field", 0.0)
        self.swarm_weights = tuple(weights.get(name, 0.0) for name in SWARM_MEASURES)
        self.needs_measures = any(w != 0.0 for w in self.swarm_weights)
        self.robot_terms = tuple((w, term_function(name)) for name, w in sorted(weights.items())
                                 if name not in TASK_TERMS or name == "dispersion")  # fmt: skip
        self.has_robot = len(self.robot_terms) > 0

    @ti.func
    def robot(self, r):
        """Sum of the per-robot terms' weighted values of one robot (RobotView r)."""
        total = 0.0
        for t in ti.static(range(len(self.robot_terms))):
            total += ti.static(self.robot_terms[t][0]) * ti.static(self.robot_terms[t][1])(r)
        return total

    @ti.func
    def period(self, field_mean, robot_mean, mv):
        """f_k of a task that is not the field alone: the field's mean (over the robots that
        count), the per-robot terms' mean and the swarm measures mv (vec5, measures.SWARM)."""
        f = 0.0
        if ti.static(self.w_field != 0.0):
            f += ti.static(self.w_field) * field_mean
        if ti.static(self.has_robot):
            f += robot_mean
        for q in ti.static(range(len(SWARM_MEASURES))):
            if ti.static(self.swarm_weights[q] != 0.0):
                f += ti.static(self.swarm_weights[q]) * mv[q]
        return f


_CACHE: dict = {}
FIELD = Task(())  # the study's fitness, the field alone: what observe's probe launch compiles


def task_for(cfg: SimConfig) -> Task:
    """The Task instance of a configuration (one per task and process: each compiles once)."""
    if not cfg.task:
        return FIELD
    task = _CACHE.get(cfg.task)
    if task is None:
        task = _CACHE[cfg.task] = Task(cfg.task)
    return task


def reference_period(cfg: SimConfig, field_mean, view: ReferenceView, measures: dict | None,
                     counted) -> np.ndarray:  # fmt: skip
    """NumPy f_k (S,) of a task that is not the field alone: field_mean (S,), the RobotView
    arrays, measures {name: (S,)} of this state, counted (S, N) bool: the robots that count."""
    task = task_for(cfg)
    f = task.w_field * field_mean
    if task.has_robot:
        total = np.zeros(view.field.shape)
        for w, fn in task.robot_terms:
            ref = getattr(fn, "reference", None)
            if ref is None:
                raise FieldError(
                    "task",
                    f"term {fn.__name__!r} has no NumPy "
                    "`reference` (optional, but the reference simulator needs it)",
                )
            total += w * np.asarray(ref(view), dtype=np.float64)
        f = f + (total * counted).sum(axis=1) / np.maximum(counted.sum(axis=1), 1)
    for name, w in zip(SWARM_MEASURES, task.swarm_weights, strict=True):
        if w != 0.0:
            f = f + w * measures[name]
    return f


__all__ = ["RobotView", "ReferenceView", "Task", "FIELD", "task_for", "dispersion", "term_function",
           "reference_period", "BUILT_IN_TERMS"]  # fmt: skip
