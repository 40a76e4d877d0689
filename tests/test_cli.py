"""``tenseg --help`` and every command's: plain text, every choice and default listed."""

from __future__ import annotations

import argparse
import re

import pytest

from tenseg_gym.cli import build_parser, main


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


COMMANDS = sorted(_subparsers(build_parser()))


def _help(argv: list[str], capsys) -> str:
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


def test_every_command_is_there():
    assert {"paper", "bench", "train", "eval", "warmup"} <= set(COMMANDS)


@pytest.mark.parametrize("argv", [[], *([name] for name in COMMANDS)])
def test_help_is_plain_text(argv, capsys):
    text = _help(argv, capsys)
    assert "``" not in text and ":mod:" not in text and ":func:" not in text
    assert not re.search(r":\w+:`", text)


@pytest.mark.parametrize("command", COMMANDS)
def test_help_lists_every_choice_and_every_default(command, capsys):
    text = _help([command], capsys)
    parser = _subparsers(build_parser())[command]
    for action in parser._actions:
        if not action.option_strings or action.help == argparse.SUPPRESS:
            continue
        flag = action.option_strings[-1]
        assert action.help, f"{command} {flag} has no help"
        # argparse choices, or a comma-separated list type that carries its choices
        choices = action.choices or getattr(action.type, "choices", None)
        for choice in choices or ():
            assert str(choice) in text, f"{command} {flag}: {choice}"
        if action.default not in (None, False, argparse.SUPPRESS):
            assert f"(default: {action.default})" in text, f"{command} {flag}"
        elif action.default is None and not action.required and choices:
            # a choice left out: the help says what happens instead (in words)
            assert "default" in action.help, f"{command} {flag}"


def test_eval_help_names_every_scripted_policy(capsys):
    from agents.evaluate import NAMED

    text = _help(["eval"], capsys)
    for name in NAMED:
        assert f" {name} " in text, name


def test_bench_list_flags_name_their_choices(capsys):
    text = _help(["bench"], capsys)
    for choice in ("x-paper", "icosahedron", "delta12", "cable-lengths", "linear", "large",
                   "luenberger", "ukf"):  # fmt: skip
        assert choice in text
    assert "(default: 10; --quick: 4)" in text  # --seeds
