"""Every command of every entry point says what each of its options and arguments is for."""

import argparse
import subprocess
from importlib.metadata import version

import pytest

import agent.process
import agent.warmup
import deploy.cli
import deploy.floor
import viz.logger
import world.process
from agent.code_id import agent_code_id
from world.fingerprint import code_fingerprint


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


def test_version_names_the_install_and_the_code_its_runs_are_known_by(vform, env):
    """What to compare across the machines of a multi-host run: the fingerprints a summary carries."""
    out = subprocess.run([*vform, "--version"], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith(f"vform {version('vformation')}: code {code_fingerprint()} in-process, "
                                 f"{code_fingerprint(processes=True)} as processes")
    assert f"robot code {agent_code_id()}" in out.stdout
