"""Every command of every entry point says what each of its options and arguments is for."""

import argparse

import pytest

import agent.process
import agent.warmup
import deploy.cli
import deploy.floor
import viz.logger
import world.process


def undocumented(parser: argparse.ArgumentParser, path: str):
    """(command, option) of every action without help text, through the subcommands."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from undocumented(sub, f"{path} {name}")
        elif not action.help and not isinstance(action, argparse._HelpAction):
            yield path, "/".join(action.option_strings) or action.dest


@pytest.mark.parametrize("name, build", [
    ("vform", deploy.cli.build_parser), ("python -m world", world.process.build_parser),
    ("python -m agent", agent.process.build_parser), ("python -m viz", viz.logger.build_parser),
    ("python -m deploy.floor", deploy.floor.build_parser), ("python -m agent.warmup", agent.warmup.build_parser),
])
def test_every_option_has_help(name, build):
    assert list(undocumented(build(), name)) == []


def test_the_check_finds_an_option_without_help():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers()
    sub.add_parser("go").add_argument("--fast", action="store_true")
    assert list(undocumented(ap, "x")) == [("x go", "--fast")]


@pytest.mark.parametrize("part, argv", [("agent", ["--id", "-1"]), ("world", ["obstacles", "--seed", "-3"]),
                                        ("viz", ["--wait", "0"])])
def test_a_part_started_through_vform_names_itself_so_in_its_usage_and_errors(part, argv, capsys):
    """`vform agent -- --id -1` said "python -m agent: error", a command the user had not typed."""
    with pytest.raises(SystemExit) as exc:
        deploy.cli.main([part, "--", *argv])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and f"usage: vform {part} " in err and f"\nvform {part}: error: argument" in err
    with pytest.raises(SystemExit):
        {"agent": agent.process, "world": world.process, "viz": viz.logger}[part].main(argv)
    assert f"\npython -m {part}: error: argument" in capsys.readouterr().err
