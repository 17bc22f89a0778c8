"""Behaviour measures of the follow-up studies (docs/followups.md.md section D): their names, the
definitions, and what the host derives from the kernels' sums.

The kernels (`kernels_lanes.measure_lanes`, `kernels_general.measure_swarm`) and the NumPy
oracle (`reference.measures`) sample every measure where f_k is sampled: at the state s_k of
each control period k = 0 .. T - 1, before the robots act. Per period, with N robots and centre
distances d_ij:

- alignment (D.2): (1/N) sum_i [n_i > 0] |e^{i theta_i} + sum_{j in A_i} e^{i theta_j}| /
  (n_i + 1), A_i = {j != i : d_ij < 2 m} (every robot that close, not the <= 4 perceived).
- cohesion (D.4), M_i = {j : 0 < d_ij <= 2 m}, c_i = 0 where M_i is empty, cohesion =
  (1/N) sum_i c_i. "corrected" (4b, MAP-Elites): c_i = 1 - |mean_{j in M_i} (p_j - p_i)| / 2.
  "original" (4a): c_i = 1 - |m| / 2, m the mean of the non-zero entries of (p_j - p_k) over
  j in M_i and every robot k, x and y separately (an axis with no non-zero entry gives 0).
- separation (D.5), a collision being 0 < d_ij <= 0.2 m: "corrected" (5b) the fraction of
  robots with at least one; "original" (5a) (1/N) sum_i #collisions_i (2 pairs / N).
- n_groups (D.6): connected components of the graph with edges 0 < d_ij < 2 m.
- movement (D.3): (1/N) sum_i min(1, |p_i(t) - p_i(0)| / 10 m), p_i(0) the position given to
  the last `Simulator.reset` / `set_state` (the spawn, in `evaluate` and the re-tests).
- robot_field: each robot's G(p_i) / field_max; group_field (D.1, gradient_sub): its mean
  over each group of `SimConfig.groups` (0 for an empty group).

A run returns each as its time average over the run's periods; the study returns n_groups and
(GECCO 2022) movement as their instantaneous value instead, so `n_groups_final` and
`movement_final` are the values at the run's last period, k = T - 1.
"""

from __future__ import annotations

import numpy as np

from ..config import MEASURE_DEFINITIONS, SWARM_MEASURES, fail

NEIGHBOUR_RADIUS = 2.0  # m: alignment (strict), cohesion (inclusive) and n_groups (strict)
COLLISION_DISTANCE = 0.2  # m: separation's collision, 0 < d <= this
MOVEMENT_SCALE = 10.0  # m: movement saturates at this distance from p_i(0)

SWARM = SWARM_MEASURES  # one value per period (the names live in config: task terms too)
N_SWARM = len(SWARM)
FINAL = ("n_groups_final", "movement_final")  # the value at the last period
MEASURES = SWARM + FINAL + ("robot_field", "group_field")  # every name a run can return

# Column q of the kernels' per-swarm sums (S, SUMS): the five sums over the launch's periods,
# then n_groups and movement at its last period.
SUMS = N_SWARM + len(FINAL)

DOCS = {
    "alignment": "mean over robots of the order of each robot with every robot closer than 2 m "
                 "(0 for a robot with none); D.2",
    "cohesion": "mean over robots of 1 - |mean offset to the robots within 2 m| / 2 (0 for a "
                "robot with none); D.4b, or D.4a with measure_definitions = 'original'",
    "separation": "fraction of robots with another robot 0 < d <= 0.2 m away; D.5b, or with "
                  "'original' (D.5a) the mean number of such robots per robot",
    "n_groups": "time average of the number of connected components, edges 0 < d < 2 m; D.6",
    "movement": "time average of the mean over robots of min(1, distance from p(0) / 10 m); D.3",
    "n_groups_final": "n_groups at the last period (the study's value; D.6)",
    "movement_final": "movement at the last period (GECCO 2022's value; D.3)",
    "robot_field": "each robot's time-averaged G / field_max, (S, N)",
    "group_field": "robot_field averaged over each group of SimConfig.groups, (S, G); D.1",
}  # fmt: skip

# CF-style (long_name, units) of each measure where a file logs it (behaviour.h5, run files'
# descriptors); units "1": dimensionless (n_groups: a count)
LABELS = {
    "alignment": ("alignment: local order with the robots within 2 m (D.2)", "1"),
    "cohesion": ("cohesion: 1 - |mean offset to the robots within 2 m| / 2 (D.4)", "1"),
    "separation": ("separation: robots with another within 0.2 m (D.5)", "1"),
    "n_groups": ("number of groups: connected components within 2 m (D.6)", "1"),
    "movement": ("movement: mean min(1, distance from the spawn / 10 m) (D.3)", "1"),
    "n_groups_final": ("number of groups at the last period (D.6)", "1"),
    "movement_final": ("movement at the last period (D.3)", "1"),
    "robot_field": ("each robot's time-averaged field value G / field_max (D.1)", "1"),
    "group_field": ("robot_field averaged over each group (D.1)", "1"),
}

__all__ = [
    "MEASURES", "SWARM", "N_SWARM", "FINAL", "SUMS", "DOCS", "LABELS", "MEASURE_DEFINITIONS",
    "NEIGHBOUR_RADIUS", "COLLISION_DISTANCE", "MOVEMENT_SCALE", "check_names", "group_field",
    "from_sums",
]  # fmt: skip


def check_names(names, groups=None) -> tuple[str, ...]:
    """The measure names asked for, validated (a sequence of MEASURES, no repeats); group_field
    only for a heterogeneous config (groups not None)."""
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        fail("measures", f"a list of names from {', '.join(MEASURES)}", names)
    out = tuple(names)
    bad = [n for n in out if n not in MEASURES]
    if bad or len(set(out)) != len(out):
        fail("measures", f"distinct names from {', '.join(MEASURES)}", names)
    if "group_field" in out and groups is None:
        fail("measures", "group_field only with SimConfig.groups set", names)
    return out


def group_field(robot_field, groups) -> np.ndarray:
    """robot_field (S, N) -> (S, G): the mean over each group's robots (groups = sizes by robot
    index, as SimConfig.groups), 0 for a group of size 0 (D.1 divides by max(size, 1))."""
    rf = np.asarray(robot_field, dtype=np.float64)
    sizes = np.asarray(groups, dtype=np.int64)
    if sizes.sum() != rf.shape[-1]:
        raise ValueError(f"groups: sizes {tuple(sizes)} do not add up to {rf.shape[-1]} robots")
    edges = np.concatenate([[0], np.cumsum(sizes)])
    out = np.zeros((*rf.shape[:-1], len(sizes)))
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        if b > a:
            out[..., k] = rf[..., a:b].mean(axis=-1)
    return out


def from_sums(sums, field_sum, n: int, field_max: float, groups=None) -> dict[str, np.ndarray]:
    """The measures of n periods from the kernels' sums: sums (S, SUMS) as in SUMS, field_sum
    (S, N) the sum of G over the periods -> {name: (S,) float64, robot_field (S, N), and with
    groups group_field (S, G)}."""
    sums = np.asarray(sums, dtype=np.float64)
    out = {name: sums[:, q] / n for q, name in enumerate(SWARM)}
    for q, name in enumerate(FINAL):
        out[name] = sums[:, N_SWARM + q].copy()
    out["robot_field"] = np.asarray(field_sum, dtype=np.float64) / (n * field_max)
    if groups is not None:
        out["group_field"] = group_field(out["robot_field"], groups)
    return out
