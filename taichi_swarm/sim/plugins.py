"""What a run file records of a configuration's plug-ins (docs/controllers.md "Plug-ins as
data"): for each plug-in part, its spec, module, name, source file and the SHA-256 of that
file, so that a log says which code made it."""

from __future__ import annotations

import hashlib
import importlib
import inspect

from ..config import CONTROLLERS, TASK_TERMS, SimConfig


def source_record(spec: str) -> dict:
    """{"spec", "module", "name", "file", "sha256"} of a plug-in "package.module:name" (the
    digest "" when its file cannot be read)."""
    module, name = spec.split(":")
    path = inspect.getsourcefile(importlib.import_module(module)) or ""
    try:
        with open(path, "rb") as fh:
            digest = hashlib.sha256(fh.read()).hexdigest()
    except OSError:
        digest = ""
    return {"spec": spec, "module": module, "name": name, "file": path, "sha256": digest}


def plugin_record(cfg: SimConfig) -> dict:
    """{"controller": record} for a plug-in controller and {"task": [record, ...]} for the
    task's plug-in terms (`source_record`); {} when every part is built in."""
    out: dict = {}
    if cfg.controller not in CONTROLLERS:
        out["controller"] = source_record(cfg.controller)
    terms = [source_record(name) for name, _ in cfg.task if name not in TASK_TERMS]
    if terms:
        out["task"] = terms
    return out


__all__ = ["plugin_record", "source_record"]
