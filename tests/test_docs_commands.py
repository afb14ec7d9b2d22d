"""Every option that a `vform` command in the README or docs/ names is one that command takes: a renamed or
removed option must not live on in the documentation."""

import argparse
import re
from pathlib import Path

from agent.process import build_parser as agent_parser
from deploy.cli import build_parser
from viz.logger import build_parser as viz_parser
from world.process import build_parser as world_parser

ROOT = Path(__file__).resolve().parent.parent
OPTION = re.compile(r"(?<![\w-])(--[a-z][a-z0-9-]*)")


def _options(parser: argparse.ArgumentParser) -> set[str]:
    return {o for a in parser._actions for o in a.option_strings}


def _commands(text: str) -> list[str]:
    """`vform ...` in inline code, and each `vform ...` of a code block up to a comment, pipe, redirect or ';'."""
    found = re.findall(r"`(vform [^`]+)`", text)
    for block in re.findall(r"```[a-z]*\n(.*?)```", text, re.S):
        found += re.findall(r"(vform [^\n#;|>]*)", block.replace("\\\n", " "))
    return found


def unknown_options(text: str) -> list[tuple[str, str]]:
    """(command, option) for each option a vform command in text names that its parser does not take. What follows
    '--' is the part's own (vform world/agent/viz -- ..., and a robot's: vform robots IDS -- ...)."""
    subs = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    own = {"world": _options(world_parser()), "agent": _options(agent_parser()), "viz": _options(viz_parser())}
    own["robots"] = own["agent"]
    bad = []
    for command in _commands(text):
        words = command.split()
        if len(words) < 2 or words[1] not in subs:
            continue  # prose naming the command, or a subcommand being introduced
        sub, rest = words[1], words[2:]
        ours, theirs = (rest[:rest.index("--")], rest[rest.index("--") + 1:]) if "--" in rest else (rest, [])
        takes = own[sub] | {"--help"} if sub in ("world", "agent", "viz") else _options(subs[sub])
        bad += [(command, o) for w in ours for o in OPTION.findall(w) if o not in takes]
        if sub in own:
            bad += [(command, o) for w in theirs for o in OPTION.findall(w) if o not in own[sub]]
    return bad


def test_the_check_finds_an_option_no_command_takes():
    text = ("Run `vform sim obstacles --seed 1 --speedy`.\n"
            "```\nhost$ vform robots 0-3 -- --connect tcp/h:1 --fast\n```\n")
    assert unknown_options(text) == [("vform sim obstacles --seed 1 --speedy", "--speedy"),
                                     ("vform robots 0-3 -- --connect tcp/h:1 --fast", "--fast")]


def test_every_option_the_docs_name_is_one_its_command_takes():
    pages = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    counted = sum(len(_commands(p.read_text())) for p in pages)
    assert counted > 300  # the docs' commands were found at all (358 when written)
    bad = {p.name: b for p in pages if (b := unknown_options(p.read_text()))}
    assert not bad, bad
