"""Every subcommand describes itself, every argument says what it takes, every option its default."""

import argparse

import pytest

from estimator.main import DefaultsHelp, build_parser


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices.items())


@pytest.mark.parametrize("name,parser", _subcommands(), ids=lambda x: x if isinstance(x, str) else "")
def test_every_argument_has_help_and_every_option_its_default(name, parser):
    assert parser.description, f"ram {name} has no description"
    fmt = DefaultsHelp(prog="ram")
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        what = f"ram {name} {'/'.join(action.option_strings) or action.dest}"
        assert action.help and len(action.help) > 8, f"{what} has no help text"
        if action.option_strings and not action.required and action.default not in (None, False, argparse.SUPPRESS):
            assert "default" in fmt._get_help_string(action).lower(), what
