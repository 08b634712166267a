"""Every command, subcommand, option and argument of `regpipe` says what it is for in `--help`."""

import argparse

import pytest

from regpipe.cli import COMMANDS, main
from regpipe.cli.parser import build_parser


def parsers(parser: argparse.ArgumentParser, path: str = "regpipe"):
    """``(path, parser)`` for the parser and every subparser under it, however deep."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from parsers(sub, f"{path} {name}")


def actions():
    """``(where, action)`` for every action of every parser; a subcommand's own help is the entry argparse lists
    for it under its parent (its _ChoicesPseudoAction)."""
    for path, parser in parsers(build_parser()):
        for action in parser._actions:
            name = "/".join(action.option_strings) or action.dest
            yield f"{path} {name}", action
            if isinstance(action, argparse._SubParsersAction):
                for choice in action._choices_actions:
                    yield f"{path} {choice.dest} (the subcommand)", choice


def test_the_walk_finds_every_command_and_the_options_named_in_the_issue():
    found = dict(actions())
    assert {path.split()[1] for path, _ in parsers(build_parser()) if " " in path} == set(COMMANDS)
    for where in ("regpipe run --seed", "regpipe run --json", "regpipe bench --executor", "regpipe report dir",
                  "regpipe plugins --json", "regpipe datasets fetch name", "regpipe datasets fetch (the subcommand)"):
        assert where in found, sorted(found)


@pytest.mark.parametrize("where, action", list(actions()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_action_has_help(where, action):
    text = action.help
    assert text and text is not argparse.SUPPRESS and text.strip(), f"{where}: no help text"


def test_a_table_command_takes_wide():
    for path, parser in parsers(build_parser()):
        if path in ("regpipe bench", "regpipe report", "regpipe run", "regpipe plugins", "regpipe datasets"):
            assert any("--wide" in a.option_strings for a in parser._actions), path


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_help_shows_every_option_with_its_text(command, capsys):
    with pytest.raises(SystemExit) as exited:
        main([command, "--help"])
    assert exited.value.code == 0
    shown = "".join(capsys.readouterr().out.split())  # argparse wraps the text (at hyphens too): compare unwrapped
    parser = dict(parsers(build_parser()))[f"regpipe {command}"]
    for action in parser._actions:
        assert all(option in shown for option in action.option_strings)
        assert "".join(action.help.split()) in shown, action.help
