"""The paper reproduction's published page (docs/results/paper/): the folder stays small, and its
replay is rebuilt on a clone from the committed controllers file alone: the first frames of a
short recording from behaviour_controllers.json equal the page's, bit for bit."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
from helpers import cli

from taichi_swarm.study.behaviour import read_controllers

PAPER = Path(__file__).resolve().parents[1] / "docs" / "results" / "paper"
PAGE, CONTROLLERS = PAPER / "report.html", PAPER / "behaviour_controllers.json"
MAX_BYTES = 8 * 2**20


def page_payload() -> dict:
    text = PAGE.read_text()
    match = re.search(r'<script type="application/json" id="tsr-data">(.*?)</script>', text, re.S)
    assert match, "report.html holds no replay"
    return json.loads(match.group(1).replace("<\\/", "</"))


def test_the_folder_stays_under_8_mb():
    size = sum(p.stat().st_size for p in PAPER.rglob("*") if p.is_file())
    assert size < MAX_BYTES, f"docs/results/paper holds {size / 2**20:.1f} MiB"


def test_the_page_and_the_controllers_file_are_of_one_recording():
    data = page_payload()
    exp, best, settings, sources = read_controllers(CONTROLLERS)
    assert exp.name == "paper" and len(sources) == 90  # 3 arenas x 30 runs
    assert [a["arena"] for a in data["arenas"]] == sorted(best) == [10.0, 30.0, 45.0]
    for a in data["arenas"]:
        c = best[a["arena"]]
        assert a["run"] == c.run and a["evolution_fitness"] == c.fitness
        assert a["frames"] == round(settings.get("duration") or 600.0) * 10 // data["every"]


def test_the_replay_rebuilds_from_the_controllers_file(tmp_path):
    data = page_payload()
    out = tmp_path / "behaviour.h5"
    # the first two frames (periods 0 and every) of each arena's first recording: a short run
    seconds = (data["every"] + 1) * 0.1
    proc = cli("behaviour", str(CONTROLLERS), "--out", str(out), "--repetitions", "1",
               "--duration", f"{seconds:.1f}", "--arch", "cpu")  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    import h5py

    with h5py.File(out, "r") as f:
        for a in data["arenas"]:
            got = f[f"arena{a['arena']:g}/positions"][0, :: data["every"]]
            page = np.frombuffer(base64.b64decode(a["positions"]), "<f4")
            page = page.reshape(a["repetitions"], a["frames"], a["robots"], 2)[0, : len(got)]
            assert len(got) == 2
            np.testing.assert_array_equal(got, page, err_msg=f"{a['arena']} m")
