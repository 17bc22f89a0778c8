"""backend.init's settings: fast-math off by default and recorded; a bad value or a second,
different setting in the same process is refused with a line naming the field."""

from __future__ import annotations

import pytest

from taichi_swarm import backend
from taichi_swarm.config import FieldError


def test_fast_math_is_off_by_default_and_reported():
    assert backend.fast_math() is False
    assert backend.backend_info()["fast_math"] is False


def test_bad_or_other_fast_math_is_refused():
    with pytest.raises(FieldError, match=r"^fast_math: expected true or false"):
        backend.init("cpu", fast_math="yes")
    with pytest.raises(RuntimeError, match=r"^fast_math: Taichi already runs with fast_math"):
        backend.ensure_init("cpu", fast_math=True)
    backend.ensure_init("cpu", fast_math=False)  # the setting that runs: fine
