import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent


@pytest.fixture
def vform():
    """The installed vform console script."""
    exe = VENV_BIN / "vform"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "deploy.cli"]


@pytest.fixture
def env():
    e = dict(os.environ)
    e["PYTHONPATH"] = str(ROOT)
    return e
