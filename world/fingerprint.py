"""What decides a run's outcome, as short hashes: the code (the controller, the world's step and metrics, the
built-in scenarios) and a scenario file's content. vform stats keys its stored results by them; summaries and
recordings carry them, so a run says what made it. Not imported by the in-process engine: it is no outcome source."""

from __future__ import annotations

import ast
import hashlib
import json
import tomllib
from pathlib import Path

from world.scenario import scenario_file


def _meaning(path: Path) -> bytes:
    """A source file as what it does: Python as its syntax tree without docstrings, TOML as its data,
    so that comments, docstrings and layout do not change the fingerprint."""
    text = path.read_text()
    if path.suffix == ".toml":
        return json.dumps(tomllib.loads(text), sort_keys=True).encode()
    tree = ast.parse(text)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (isinstance(body, list) and body and isinstance(body[0], ast.Expr)
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str)):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode()


OUTCOME_PACKAGES = ("agent", "world")


ENGINE = ("world/engine.py",)
PROCESSES = ("world/process.py", "agent/process.py")  # a run as real processes (vform stats --mode)


def outcome_sources(root: Path, entries: tuple[str, ...] = ENGINE) -> list[Path]:
    """The modules of agent/ and world/ that the entries (by default the in-process engine, world/engine.py, which
    runs every in-process sweep) import, directly or not, and the scenario files. Transport and process code (the
    robot and world processes, the inbox) cannot change an in-process run, so it is left out of its sources."""
    todo, seen = [root / e for e in entries], set()
    while todo:
        f = todo.pop()
        if f in seen or not f.exists():
            continue
        seen.add(f)
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for parts in (name.split(".") for name in names):
                if parts[0] in OUTCOME_PACKAGES and len(parts) > 1:
                    todo.append(root.joinpath(*parts[:-1], parts[-1] + ".py"))
    return sorted([*seen, *root.glob("world/scenarios/*.toml")])


def code_fingerprint(root: Path | None = None, processes: bool = False) -> str:
    """A short hash of what decides a run's outcome (outcome_sources: the controller, the world's step and
    metrics, the scenario files). Stored with every result, so a resumed sweep can tell runs measured
    with other code. With processes, of a run as real processes: the process and transport code too."""
    root = root or Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for f in outcome_sources(root, ENGINE + PROCESSES if processes else ENGINE):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + _meaning(f) + b"\0")
    return h.hexdigest()[:12]


def scenario_id(scenario: str) -> str:
    """A scenario as the results know it: a built-in by name (the code fingerprint covers its file), a file by
    its path and what it holds, so a file edited since its runs is measured again rather than taken for them."""
    path = scenario_file(scenario)
    if path is None:
        return scenario
    try:
        data = json.dumps(tomllib.loads(path.read_text()), sort_keys=True)  # comments and layout aside
    except (OSError, ValueError):  # unreadable or not TOML: load_scenario says why when the run starts
        return scenario
    return f"{scenario}#{hashlib.sha256(data.encode()).hexdigest()[:12]}"


def provenance(scenario: str, processes: bool = False) -> dict:
    """The summary's and the recording's word on what ran: the code's fingerprint (of a run as real processes, the
    process code's too, as vform stats --mode stores it), the scenario as stats keys it."""
    return {"code": code_fingerprint(processes=processes), "scenario_id": scenario_id(scenario)}
