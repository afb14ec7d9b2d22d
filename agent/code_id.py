"""The robot's code as a short hash of the agent package's files, byte for byte. The world's setup reply carries
its own: a robot on another machine with other code (an edit, another version with the same message layout) would
run another controller than the one the run is said to run, and is refused unless told otherwise (--other-code)."""

from __future__ import annotations

import hashlib
from pathlib import Path


def agent_code_id() -> str:
    h = hashlib.sha256()
    for f in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:12]
