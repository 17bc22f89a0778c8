"""The repository is complete on a clone: every file the README and the docs link to exists, and
no tracked file names a path outside the repository (the project's `shared/` folder is not the
users')."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TRACKED = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True,
                         check=False).stdout.split()  # fmt: skip
TEXT = [p for p in TRACKED if p.endswith((".md", ".py", ".toml", ".txt", ".ipynb", ".cfg"))
        or Path(p).name in ("Makefile", "run")]  # fmt: skip
LINK = re.compile(r"\]\(([^)\s#]+)(?:#[^)]*)?\)")


@pytest.mark.skipif(not TRACKED, reason="not a git checkout")
@pytest.mark.parametrize("page", [p for p in TEXT if p.endswith(".md")])
def test_every_linked_file_exists(page):
    text = (ROOT / page).read_text()
    missing = [target for target in LINK.findall(text)
               if "://" not in target and not target.startswith("mailto:")
               and not (ROOT / page).parent.joinpath(target).exists()]  # fmt: skip
    assert not missing, f"{page} links to missing files: {missing}"


@pytest.mark.skipif(not TRACKED, reason="not a git checkout")
def test_no_tracked_file_names_a_path_outside_the_repo():
    outside = re.compile(r"\.\./shared|shared/(reference|SPEC|notes)")
    found = [p for p in TEXT if p != "tests/test_repo.py"
             and outside.search((ROOT / p).read_text(errors="replace"))]  # fmt: skip
    assert not found, f"paths outside the repository in {found}"


def test_the_study_data_ships_with_the_package():
    from taichi_swarm import data

    assert data.STUDY_EVOLUTION.stat().st_size > 3_000_000
    assert data.STUDY_CONTROLLERS.stat().st_size > 8_000
    assert "taichi_swarm/data/study_evolution.h5" in TRACKED
