"""The config reference (study/config_reference.py, docs/config.md): every field of every table
has its entry in the dataclasses' metadata, and the committed page is what the generator writes,
so a field added without documentation, or a page left stale, fails here."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import pytest

from taichi_swarm.config import setting
from taichi_swarm.study import config_reference as ref

PAGE = Path(__file__).resolve().parents[2] / "docs" / "config.md"


@pytest.mark.parametrize("cls", [c for _, c, _ in ref.TABLES], ids=lambda c: c.__name__)
def test_every_field_has_its_entry(cls):
    assert ref.missing(cls) == []
    for f in dataclasses.fields(cls):
        assert f.metadata["source"] or f.name == "sim", f.name  # [sim] is the model's own table


def test_a_field_without_an_entry_is_found():
    @dataclass
    class Grown:
        documented: int = setting(1, "what it is", "m", "ours")
        forgotten: int = 2

    assert ref.missing(Grown) == ["forgotten"]


def test_the_page_is_what_the_generator_writes():
    assert PAGE.read_text() == ref.page(), (
        "docs/config.md is stale: python -m taichi_swarm.study.config_reference --out "
        "docs/config.md"
    )


def test_the_page_names_every_key_with_its_unit_and_accepted_values():
    text = ref.page()
    for _, cls, _ in ref.TABLES:
        for f in dataclasses.fields(cls):
            assert f"| `{f.name}` |" in text
    assert "| `arena_size` | `float` | m | `10.0` |" in text
    assert "`circle`, `linear`, `bimodal`, `map`" in text  # the landscape's accepted values
    assert '| `controller` | `str` |  | `"original"` |' in text
