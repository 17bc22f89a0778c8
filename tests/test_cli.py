"""cli: library errors in the command line's words, and --config on every sub-command."""

from __future__ import annotations

import pytest

from taichi_swarm import cli
from taichi_swarm.config import FieldError


@pytest.mark.parametrize(("exc", "line"), [
    (FieldError("out_dir", "x holds one; `resume` continues it, `overwrite` replaces it"),
     "--out: x holds one; --resume continues it, --overwrite replaces it"),
    (FieldError("generations", "holds 5"), "--generations: holds 5"),
    (FieldError("sim.n_robots", "expected an integer >= 1, got 0"),
     "sim.n_robots: expected an integer >= 1, got 0"),
    (ValueError("plain: text"), "plain: text"),
])  # fmt: skip
def test_library_words_become_flags(exc, line):
    assert cli._flag_words(exc) == line


def test_evolve_into_an_experiment_names_the_flags(tmp_path, capsys):
    out = tmp_path / "exp"
    out.mkdir()
    (out / "experiment.json").write_text("{}")
    assert cli.main(["evolve", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: --out: {out} already holds an experiment; --resume continues it, "
                   "--overwrite replaces it"]  # fmt: skip


def parsed(argv, toml: str | None, tmp_path):
    args = argv
    if toml is not None:
        path = tmp_path / "c.toml"
        path.write_text(toml)
        args = [*argv, "--config", str(path)]
    parser = cli.build_parser()
    ns = parser.parse_args(args)
    cli.apply_config(parser, args, ns)
    return ns


@pytest.mark.parametrize(("argv", "toml", "name", "want"), [
    (["report", "r"], '[report]\nformats = ["svg"]\n', "formats", ["svg"]),
    (["report", "r", "--formats", "png"], '[report]\nformats = ["svg"]\n', "formats", ["png"]),
    (["animate", "b.h5"], "[animate]\nfps = 5.0\nevery = 2\n", "fps", 5.0),
    (["animate", "b.h5", "--fps", "7"], "[animate]\nfps = 5.0\n", "fps", 7.0),
    (["bench"], "[bench]\nswarms = [3]\nno_reference = true\n", "swarms", [3]),
    (["summary", "r"], '[summary]\narch = "cpu"\n', "arch", "cpu"),
    (["report", "r"], None, "formats", ["png", "pdf"]),
])  # fmt: skip
def test_config_tables_fill_the_flags_not_given(tmp_path, argv, toml, name, want):
    assert getattr(parsed(argv, toml, tmp_path), name) == want


def test_a_config_table_names_unknown_keys(tmp_path):
    with pytest.raises(
        ValueError, match=r"\[report\]: unknown key\(s\) colour; accepted: .*formats"
    ):
        parsed(["report", "r"], "[report]\ncolour = 1\n", tmp_path)


def test_an_experiment_toml_may_hold_the_command_tables(tmp_path):
    from taichi_swarm.study.experiment import ExperimentConfig

    path = tmp_path / "e.toml"
    path.write_text('name = "x"\n[report]\nformats = ["png"]\n[bench]\nswarms = [2]\n')
    assert ExperimentConfig.from_toml(path).name == "x"
