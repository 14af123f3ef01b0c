"""The command line's own logic (icl_sumo/cli.py): its parser, how each subcommand hands
its options on, how a user error, a warning and a bad command line come out. The fault
table of whole commands is tests/test_cli_faults.py."""

from __future__ import annotations

import tomllib

import pytest

from icl_sumo.cli import build_parser, main
from icl_sumo.settings import PROJECT_ROOT

CROSSROAD = str(PROJECT_ROOT / "scenarios" / "crossroad4")


def _run(argv, capsys) -> tuple[int, str, str]:
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own exits (--help, a bad command line)
        rc = exc.code
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_show_applies_the_options_in_order_and_prints_toml(capsys):
    rc, out, err = _run(["show", CROSSROAD, "--seed", "7", "--set", "sumo.duration_s=12", "--set",
                         "sumo.duration_s=13", "--set", "traffic.penetration=0.5"], capsys)
    assert rc == 0 and err == ""
    shown = tomllib.loads(out)
    assert shown["seed"] == 7 and shown["sumo"]["duration_s"] == 13.0  # a later --set wins
    assert shown["traffic"]["penetration"] == 0.5 and shown["scenario"]["name"] == "crossroad4"


def test_a_user_error_is_one_line_and_exit_2(capsys):
    rc, out, err = _run(["show", CROSSROAD, "--set", "sumo.bogus=1"], capsys)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("error: unknown key 'sumo.bogus'")


@pytest.mark.parametrize("argv,words", [
    (["run", CROSSROAD, "--seed", "x"], "argument --seed: invalid int value: 'x'"),
    (["sweep", CROSSROAD, "--out", "o", "--workers", "0"], "argument --workers: 0 is not allowed: expected 1 or more"),
    (["sweep", CROSSROAD, "--out", "o", "--workers", "two"], "argument --workers: 'two' is not a whole number"),
    (["frobnicate"], "argument command: invalid choice: 'frobnicate'"),
    ([], "the following arguments are required: command"),
])
def test_a_bad_command_line_is_one_line_naming_help(argv, words, capsys):
    rc, out, err = _run(argv, capsys)
    assert rc == 2 and out == ""
    assert err.count("\n") == 1 and words in err and err.rstrip().endswith("--help)"), err


def test_a_moved_key_warns_in_one_line(capsys):
    rc, out, err = _run(["show", CROSSROAD, "--set", "estimation.recovery_fraction=0.1"], capsys)
    assert rc == 0 and tomllib.loads(out)["estimation"]["recovery"]["fraction"] == 0.1
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: estimation.recovery_fraction is now "
                                                   "estimation.recovery.fraction")


def test_every_subcommand_has_help_and_the_network_commands_list(capsys):
    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices  # argparse keeps them there
    assert {"run", "sweep", "study", "report", "show", "network"} <= set(commands)
    for name in ("run", "sweep", "study", "report", "show"):
        rc, out, _ = _run([name, "--help"], capsys)
        assert rc == 0 and out.startswith(f"usage: python -m icl_sumo {name}")
    rc, out, _ = _run(["network", "list"], capsys)
    assert rc == 0 and {"annarbor", "plymouth"} <= set(out.split())
