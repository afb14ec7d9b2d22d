"""The suite's own guard (conftest.py): a test that leaves a process running fails, naming it, and the process is
killed, even an orphan whose parent exited first."""

import subprocess
import sys
from pathlib import Path

LEAKY = '''
import subprocess, sys

def test_leaves_an_orphan():  # its child exits at once, leaving a sleeping grandchild
    subprocess.run([sys.executable, "-c", "import subprocess, sys; "
                    "subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(61)'])"], check=True)

def test_cleans_up():
    subprocess.run([sys.executable, "-c", "pass"], check=True)
'''


def test_a_test_that_leaves_a_process_behind_fails_naming_it(tmp_path, env):
    (tmp_path / "conftest.py").write_text((Path(__file__).parent / "conftest.py").read_text())
    (tmp_path / "test_leaky.py").write_text(LEAKY)
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                         capture_output=True, text=True, env={**env, "VFORM_TEST_LINGER_S": "1"}, cwd=tmp_path,
                         timeout=120)
    assert "2 passed, 1 error" in out.stdout, out.stdout
    assert "ERROR test_leaky.py::test_leaves_an_orphan - Failed: 1 processes" in out.stdout, out.stdout
    assert "Failed: 1 processes still running 1 s after the test: " in out.stdout
    assert "import time; time.sleep(61)" in out.stdout
    left = subprocess.run(["pgrep", "-f", "time.sleep\\(61\\)"], capture_output=True, text=True)
    assert left.stdout == "", left.stdout  # killed
