"""config: SimConfig's derived quantities and the one set of validators every check uses."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from taichi_swarm import config
from taichi_swarm.config import FieldError, SimConfig


def test_defaults_are_the_study():
    cfg = SimConfig()
    assert cfg.duration == config.STUDY_DURATION == 600.0
    assert (cfg.substeps, cfg.n_periods, cfg.n_cells) == (2, 6000, 250)
    assert cfg.spawn_box_side == pytest.approx(3.0)
    assert cfg.reservoir_shape == (9, 9) and cfg.reservoir_range == 1.0
    paper = SimConfig(controller="paper")
    assert paper.reservoir_shape == (2, 9, 9) and paper.reservoir_range == 2.0
    assert not cfg.uses_grid and SimConfig(n_robots=config.GRID_THRESHOLD + 1).uses_grid


def test_round_trip_through_a_dict():
    cfg = SimConfig(arena_size=30.0, landscape="bimodal", walls=True)
    assert SimConfig.from_dict(cfg.to_dict()) == cfg
    assert SimConfig.from_dict({"arena_size": 30}).arena_size == 30.0  # TOML's ints


@pytest.mark.parametrize(
    ("check", "value", "ok"),
    [
        (config.is_int, 3, True), (config.is_int, np.int64(3), True), (config.is_int, True, False),
        (config.is_int, 3.0, False), (config.is_number, 2.5, True),
        (config.is_number, np.float32(2.5), True), (config.is_number, math.inf, False),
        (config.is_number, math.nan, False), (config.is_number, False, False),
        (config.is_number, "1", False),
    ],
)  # fmt: skip
def test_type_predicates(check, value, ok):
    assert check(value) is ok


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: config.check_int("runs", 0), "runs: expected an integer >= 1, got 0"),
        (lambda: config.check_int("k", 1.5, minimum=0), "k: expected an integer >= 0, got 1.5"),
        (lambda: config.check_positive("dt", -1), "dt: expected a positive number, got -1"),
        (lambda: config.check_non_negative("m", -0.1), "m: expected a number >= 0, got -0.1"),
        (lambda: config.check_bool("walls", 1), "walls: expected true or false, got 1"),
        (lambda: config.check_choice("arch", "tpu", ("cpu", "cuda")),
         "arch: expected one of cpu, cuda, got 'tpu'"),
    ],
)  # fmt: skip
def test_validators_name_the_field_and_what_is_accepted(call, message):
    with pytest.raises(FieldError) as err:
        call()
    assert str(err.value) == message
    assert err.value.field == message.split(":")[0]
    assert isinstance(err.value, ValueError)  # callers that catch ValueError keep working


def test_validators_return_the_checked_value():
    assert config.check_int("n", np.int32(4)) == 4 and config.check_positive("x", 2) == 2.0
    assert config.check_choice("c", "grid", ("grid",)) == "grid"


def test_check_keys_names_the_strays(tmp_path):
    with pytest.raises(ValueError, match=r"here: unknown key\(s\) b; accepted: a"):
        config.check_keys({"a": 1, "b": 2}, {"a"}, "here")
    with pytest.raises(ValueError, match="expected a table of settings, got list"):
        config.check_keys([1], {"a"}, "here")


def test_load_toml_errors(tmp_path):
    with pytest.raises(ValueError, match="config: no such file"):
        config.load_toml(tmp_path / "none.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = [")
    with pytest.raises(ValueError, match="is not valid TOML"):
        config.load_toml(bad)
    good = tmp_path / "good.toml"
    good.write_text("[sim]\nn_robots = 5\n")
    assert SimConfig.from_toml(good, table="sim").n_robots == 5


def test_something_else_than_a_file_is_named_not_opened(tmp_path):
    """A directory, a device or a FIFO given as a TOML file: what it is, not "no such file" (and
    a FIFO is never opened: that would block until something writes into it)."""
    from helpers import fifo

    with pytest.raises(ValueError, match=f"^config: '{tmp_path}' is a directory, not a regular "
                       "file$"):  # fmt: skip
        config.load_toml(tmp_path)
    with pytest.raises(ValueError, match="^config: '/dev/zero' is a character device, not a "
                       "regular file$"):  # fmt: skip
        config.load_toml("/dev/zero")
    with fifo(tmp_path / "pipe.toml") as state:
        with pytest.raises(ValueError, match="pipe.toml' is a FIFO, not a regular file$"):
            config.load_toml(tmp_path / "pipe.toml")
    assert not state["blocked"]
    assert config.file_kind(tmp_path / "none") == "missing"
    assert config.check_file("x", __file__) == Path(__file__)


def test_a_binary_file_is_named_not_decoded(tmp_path):
    binary = tmp_path / "model.toml"
    binary.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00")
    with pytest.raises(ValueError) as exc:
        config.load_toml(binary)
    assert str(exc.value).startswith(f"config: {binary} is not UTF-8 text")
    assert "codec" not in str(exc.value)


def test_an_empty_file_says_that_the_defaults_apply(tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text("# nothing set yet\n")
    with pytest.warns(UserWarning, match=f"config: {empty} holds no settings; the built-in"):
        assert config.load_toml(empty) == {}


# --------------------------------------------------------------------------------------------
# SimConfig validation
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("arena_size", -10.0),
        ("arena_size", 0.0),
        ("arena_size", math.nan),
        ("arena_size", math.inf),
        ("arena_size", "10"),
        ("cell_size", -0.04),
        ("robot_radius", -0.055),
        ("robot_radius", 6.0),  # 2r >= L
        ("dt", 0.0),
        ("duration", -600.0),
        ("duration", 0.01),  # less than one control period
        ("duration", 1e12),  # past MAX_DURATION: it computed until killed
        ("dt", 1e-7),  # past MAX_SUBSTEPS per evaluation
        ("control_period", 0.07),  # not a multiple of dt
        ("sensor_range", -2.0),
        ("spawn_spacing", -0.4),
        ("spawn_box", 0.0),
        ("max_wheel_speed", -1.0),
        ("n_robots", 0),
        ("n_robots", -14),
        ("n_robots", 2.5),
        ("n_robots", True),
        ("n_robots", config.MAX_ROBOTS + 1),
        ("collision_iterations", -1),
        ("spawn_max_draws", 0),
        ("landscape", "hill"),
        ("controller", "lstm"),
        ("walls", "yes"),
        ("reservoir_scale", -1.0),
        ("map_file", "field.npy"),  # a map file without landscape = "map"
        ("map_origin", "bottom"),  # "upper" or "lower"
        ("spawn_rule", "spiral"),
        ("spawn_box_rule", "tenth"),
        ("switch_landscape", "hill"),
        ("switch_map_file", "field.npy"),  # without switch_landscape = "map"
        ("switch_time", -1.0),
        ("field_motion", "zigzag"),
        ("field_speed", -0.1),
        ("field_heading", math.nan),
        ("field_orbit", 0.0),
    ],
)
def test_simconfig_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=field) as exc:
        SimConfig(**{field: value})
    assert "expected" in str(exc.value)  # says what is accepted


def test_simconfig_map_needs_a_file():
    with pytest.raises(ValueError, match="map_file"):
        SimConfig(landscape="map")
    with pytest.raises(ValueError, match="map_file.*npy"):
        SimConfig(landscape="map", map_file="field.txt")


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"groups": (14,)}, "groups"),  # one group is the homogeneous swarm: leave it unset
        ({"groups": (7, 8)}, "groups"),  # not n_robots
        ({"groups": (7, -1, 8)}, "groups"),
        ({"groups": (2, 2, 2, 2, 6)}, "groups"),  # more than MAX_GROUPS
        ({"group_policy": "random"}, "group_policy"),
        ({"adaptive_table": "robots"}, "adaptive_table"),  # only with group_policy = "adaptive"
        ({"adaptive_interval": 0.25}, "adaptive_interval"),
        ({"group_policy": "adaptive"}, "groups"),  # needs two groups
        ({"group_policy": "adaptive", "groups": (5, 5, 4)}, "groups"),
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_table": "x"}, "adaptive_table"),
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_thresholds": (1.0, 2.0)},
         "adaptive_thresholds"),  # not descending
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_thresholds": (9.0, 0.0)},
         "adaptive_probabilities"),  # the table has 5
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_probabilities": (1.0, 0.5)},
         "adaptive_probabilities"),
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_thresholds": (9.0, 0.0),
          "adaptive_probabilities": (1.5, 0.5)}, "adaptive_probabilities"),
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_interval": 0.05},
         "adaptive_interval"),  # shorter than a control period
        ({"group_policy": "adaptive", "groups": (7, 7), "adaptive_interval": math.pi / 10},
         "adaptive_interval"),  # no ratio of small integers
    ],
)  # fmt: skip
def test_groups_and_adaptive_settings_are_checked(changes, field):
    with pytest.raises(ValueError, match=f"^{field}: ") as exc:
        SimConfig(**changes)
    assert "\n" not in str(exc.value)


def test_groups_sizes_genome_and_adaptive_settings():
    cfg = SimConfig.from_dict({"n_robots": 20, "groups": [10, 10], "group_policy": "adaptive",
                               "adaptive_table": "robots", "adaptive_interval": 0.25})  # fmt: skip
    assert cfg.groups == (10, 10) and cfg.n_controllers == 2 and cfg.genome_size == 36
    assert cfg.reservoir_shape == (2, 9, 9) and cfg.adaptive_p == (0, 0.25, 0.5, 0.75, 0.75)
    assert cfg.adaptive_ratio == (5, 2)  # 2.5 control periods
    assert SimConfig.from_dict(cfg.to_dict()) == cfg
    assert SimConfig().n_controllers == 1 and SimConfig().genome_size == 18


def test_unknown_config_key_is_named():
    with pytest.raises(ValueError, match="arena_sise"):
        SimConfig.from_dict({"arena_sise": 10.0})


def test_times_that_no_period_of_an_evaluation_reaches():
    cfg = SimConfig(duration=5.0)
    assert cfg.unreached_times() == {}
    assert cfg.replace(duration=config.MAX_DURATION).n_periods == 864_000
    switch = cfg.replace(switch_landscape="linear")  # the default switch_time, 300 s
    assert switch.unreached_times() == {"switch_time": 300.0}
    assert switch.replace(switch_time=4.9).unreached_times() == {}  # the last period senses it
    assert switch.replace(switch_time=4.95).unreached_times() == {"switch_time": 4.95}
    fail = cfg.replace(failures={"fraction": 0.5, "time": 5.0})
    assert fail.unreached_times() == {"failures.time": 5.0}
    assert cfg.replace(failures={"hazard": 0.1, "time": 9.0}).unreached_times() == {}
