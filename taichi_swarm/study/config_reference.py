"""The config reference (docs/config.md), generated from the dataclasses' field metadata
(`config.setting`): every key of an experiment's TOML file and of its tables, with its type,
unit, default, accepted values, source and meaning. `tests/study/test_config_reference.py`
fails when a field has no entry or the page differs from what this writes, so the page cannot
drift from the code.

    python -m taichi_swarm.study.config_reference --out docs/config.md
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from ..config import RobotFailures, SensorNoise, SimConfig
from .experiment import ExperimentConfig
from .optimisers.cmaes import CMAESConfig
from .optimisers.de import DEConfig
from .optimisers.map_elites import MAPElitesConfig
from .optimisers.plugin import PluginConfig

#: (heading, the dataclass, what the table is) in the page's order
TABLES = (
    ("The experiment file (top level)", ExperimentConfig,
     "One TOML file in `runs/` is a whole experiment; `taichi-swarm evolve --config FILE`."),
    ("`[sim]`: the model", SimConfig,
     "Every number of the model (`taichi_swarm.SimConfig`; `arena_size` comes from `arenas`). "
     "Lengths in m, times in s, angles in rad."),
    ("`[sim.noise]`: sensor noise", SensorNoise,
     "The real robots' sensor noise on the 9 readings: Gaussian, then 8-bit rounding, then "
     "dropout of a quadrant."),
    ("`[sim.failures]`: robot failures", RobotFailures,
     "Robots that fail at a fixed time or at a hazard rate."),
    ("`[de]`, or `[optimiser] name = \"de\"`: Differential Evolution", DEConfig,
     "The study's optimiser, the default."),
    ("`[optimiser] name = \"cmaes\"`: CMA-ES (pycma)", CMAESConfig,
     "docs/optimisers.md and docs/followups.md."),
    ("`[optimiser] name = \"map_elites\"`: MAP-Elites (pyribs)", MAPElitesConfig,
     "CMA-ME over behaviour descriptors."),
    ("`[optimiser] name = \"package.module:Class\"`: your own optimiser", PluginConfig,
     "docs/optimisers.md; every key besides `population` and `generations` is passed to the "
     "class."),
)  # fmt: skip
SOURCES = ("**Source** says where a default comes from: *study*, the GECCO 2022 study's code; "
           "*paper*, its text where that differs; *follow-ups*, its authors' later studies; "
           "*calibrated*, `make calibrate` (docs/results/calibration); *ours*, the project's "
           "reading or choice (docs/model.md, \"Readings where the spec is silent\").")  # fmt: skip


def missing(cls) -> list[str]:
    """The fields of `cls` without their reference entry (no `doc` in their metadata)."""
    return [f.name for f in dataclasses.fields(cls) if not f.metadata.get("doc")]


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        value = f.default
    elif f.default_factory is not dataclasses.MISSING:
        value = f.default_factory()
    else:
        return "required"
    if dataclasses.is_dataclass(value):
        return "its table's defaults"
    if value is None or value == () or value == {}:
        return "unset" if value is None else "empty"
    return f"`{toml(value)}`".replace("|", "\\|")


def toml(value) -> str:
    """A default as TOML writes it: true, "circle", [0.3, 0.5]."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple | list):
        return "[" + ", ".join(toml(v) for v in value) + "]"
    return repr(value)


def _accepted(f: dataclasses.Field) -> str:
    acc = f.metadata.get("accepted")
    if acc is None:
        return ""
    if isinstance(acc, str):
        return acc
    return ", ".join(f"`{a}`" for a in acc)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(cls) -> str:
    rows = ["| key | type | unit | default | accepted | source | meaning |",
            "|---|---|---|---|---|---|---|"]  # fmt: skip
    for f in dataclasses.fields(cls):
        m = f.metadata
        rows.append(f"| `{f.name}` | `{_cell(f.type)}` | {_cell(m.get('unit', ''))} | "
                    f"{_default(f)} | {_cell(_accepted(f))} | {_cell(m.get('source', ''))} | "
                    f"{_cell(m.get('doc', ''))} |")  # fmt: skip
    return "\n".join(rows)


def page() -> str:
    """The whole of docs/config.md."""
    intro = ("Generated from the dataclasses by `python -m taichi_swarm.study.config_reference "
             "--out docs/config.md`; a test fails when a field lacks its entry or this page is "
             "stale. Unknown keys anywhere are an error that names them.")  # fmt: skip
    out = ["# Config reference", "", intro, "", SOURCES, ""]
    for heading, cls, what in TABLES:
        out += [f"## {heading}", "", what, "", table(cls), ""]
    return "\n".join(out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="write the config reference (docs/config.md)")
    p.add_argument("--out", default="docs/config.md")
    a = p.parse_args(argv)
    Path(a.out).write_text(page())


if __name__ == "__main__":
    main()
