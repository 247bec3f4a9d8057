"""Every numeric option of every ``era`` subcommand and of ``closed_loop``
refuses the extremes with one line naming the option, exit status 2."""

from __future__ import annotations

import pytest

from era_controller import cli, loop
from era_controller.argtypes import ArgumentParser, checked_float, checked_int

EXTREMES = ["nan", "inf", "-inf", "1e400", "1.7e308", "1e300", "5e-324", "2.2e-309", "1" + "0" * 400,
            "-1" + "0" * 30, "", "abc", "0x10", "True", "[]"]


def _walk(parser, path):
    for opt in parser.checked_options:
        yield path, opt
    for name, sub in parser.subcommands.items():
        yield from _walk(sub, path + [name])


ERA = list(_walk(cli.build_parser(), []))
CLOSED_LOOP = list(_walk(loop.build_parser(), []))


def test_the_walk_finds_the_options():
    names = {(" ".join(p), o) for p, o in ERA}
    assert {("eval", "--episodes"), ("eval", "--seed"), ("train", "--tau"), ("run", "--control-rate"),
            ("distill", "--max-wall-s"), ("peers train", "--steps")} <= names
    assert ("--n") in {o for _, o in CLOSED_LOOP} and len(ERA) > 50


@pytest.mark.parametrize("path,opt", ERA, ids=lambda x: " ".join(x) if isinstance(x, list) else x)
def test_era_options_refuse_the_extremes(capsys, path, opt):
    for value in EXTREMES:
        with pytest.raises(SystemExit) as exc:
            cli.main(path + [f"{opt}={value}"])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"era {' '.join(path)}: error: argument {opt}") and "within" in err[-1], err


@pytest.mark.parametrize("opt", [o for _, o in CLOSED_LOOP])
def test_closed_loop_options_refuse_the_extremes(capsys, opt):
    for value in EXTREMES:
        with pytest.raises(SystemExit) as exc:
            loop.build_parser().parse_args([f"{opt}={value}"])
        assert exc.value.code == 2
        assert f"argument {opt}" in capsys.readouterr().err


def test_in_range_numbers_pass_as_they_are():
    assert checked_int(0, 10)("10") == 10 and checked_int(-5, 5)(" -5 ") == -5
    assert checked_float(0.0, 1.0)("0.5") == 0.5 and checked_float(-1.0, 1.0)("-0.0") == 0.0
    p = ArgumentParser(prog="x")
    p.add_argument("--episodes", type=int)
    p.add_argument("--rate", type=float)
    a = p.parse_args(["--episodes", "100000000", "--rate", "2.2250738585072014e-308"])
    assert a.episodes == 10**8 and a.rate == 2.2250738585072014e-308


@pytest.mark.parametrize("path", [["frontier", "--tasks", "sine"], ["fig-energy"], ["fig3"], ["video"]],
                         ids=lambda p: p[0])
def test_an_output_file_in_no_folder_is_refused_before_the_run(capsys, tmp_path, path):
    """Found by a new user: era frontier --out /nonexistent/dir/x.png ran, then
    ended in matplotlib's FileNotFoundError traceback; now one line, exit 2."""
    for out, words in ((str(tmp_path / "no" / "x.png"), "no folder"), (str(tmp_path), "expected a file name")):
        with pytest.raises(SystemExit) as exc:
            cli.main(path + ["--out", out])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"era {path[0]}: error: argument --out: {words}"), err
