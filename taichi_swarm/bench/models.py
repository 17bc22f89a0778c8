"""The models and sizes that several bench suites time, in a module without Taichi: the command
line reads it at its start for its flags' choices and defaults (bench.controllers likewise)."""

from __future__ import annotations

# The paper preset's model: runs/paper.toml's [sim] less its duration, the calibrated drive
# (docs/model.md "Mechanisms"); tests/bench/test_controllers_versus.py checks it against the TOML.
CALIBRATED = {"wheel_efficiency": 0.6, "body_wheel_base": 0.095, "contact_friction": 0.8}

# The growth suite (bench.growth): the models timed side by side on every row (name -> SimConfig
# overrides; the NumPy reference runs the first), and the (S, N) of its large swarms' table.
GROWTH_MODELS = {"kinematic": {}, "paper": CALIBRATED}
GROWTH_LARGE = ((10, 10_000),)  # a 267 m arena: a 6683 x 6683 field grid
# ... and its whole evaluations (600 s each, from the spawn: the series' large swarms run ~1 s;
# N = 14's rows are whole evaluations already). S >= 20: a swarm's cost varies with how much it
# aggregates, and with fewer swarms one thread waits for the other's last.
GROWTH_FULL = ((50, 200), (20, 1000))
