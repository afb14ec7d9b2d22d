"""What every swarm process sets as it starts (agent/startup.py)."""

import os
import pty
import subprocess
import sys
import time

from tests.conftest import ROOT

SAY = ("import sys\n{setup}\nfor i in range(200):\n"
       "    print(f'robot {{sys.argv[1]}}: the world ended: wheels stopped, exiting {{i}}', file=sys.stderr,"
       " flush=True)\n")


def test_lines_from_many_processes_sharing_a_log_come_out_whole(tmp_path, env):
    """40 processes writing 200 lines each into one file opened for appending, as a run's processes.log: with
    Python's own stderr, 359 to 1,321 lines came out spliced with another process's."""
    log = tmp_path / "processes.log"
    code = SAY.format(setup="from agent.startup import whole_lines_on_stderr\nwhole_lines_on_stderr()")
    with open(log, "ab") as f:
        procs = [subprocess.Popen([sys.executable, "-S", "-c", code, str(i)], stdout=f, stderr=f, env=env, cwd=ROOT)
                 for i in range(40)]
        assert all(p.wait(timeout=60) == 0 for p in procs)
    lines = log.read_text().splitlines()
    assert len(lines) == 40 * 200
    assert [ln for ln in lines if ln.count("robot ") != 1 or not ln.startswith("robot ")] == []


def test_every_swarm_process_writes_its_stderr_a_line_at_a_time(env):
    probe = ("import atexit, runpy, sys\n"
             "atexit.register(lambda: sys.stdout.flush() or print(sys.stderr.line_buffering,"
             " sys.stderr.write_through, file=sys.__stdout__))\n"
             "sys.argv = ['x', '--help']\n"
             "runpy.run_module({module!r}, run_name='__main__', alter_sys=True)\n")
    for module in ("agent", "world", "viz", "deploy.cli"):
        out = subprocess.run([sys.executable, "-c", probe.format(module=module)], capture_output=True, text=True,
                             env=env, timeout=60)
        assert out.stdout.strip().splitlines()[-1] == "True False", (module, out.stdout[-300:], out.stderr[-300:])


def test_a_second_signals_end_comes_even_where_stderr_cannot_be_written(env):
    """A world or logger on a terminal that has hung up: the line's write fails, and the process still ends."""
    code = "import os\nfrom agent.startup import end_at_once\nos.close(2)\nend_at_once('world: at once', 130)\n"
    assert subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, timeout=60).returncode == 130


def test_a_second_signals_end_comes_even_while_the_terminal_takes_no_output(env):
    """Ctrl-S on a world's terminal, then Ctrl-C twice: the line's write waits for Ctrl-Q, and the end does not."""
    master, slave = pty.openpty()
    try:
        os.write(master, b"\x13")  # Ctrl-S
        time.sleep(0.2)  # the terminal takes it in
        code = "from agent.startup import end_at_once\nend_at_once('world: at once', 130)\n"
        assert subprocess.run([sys.executable, "-c", code], stderr=slave, env=env, cwd=ROOT,
                              timeout=20).returncode == 130
    finally:
        os.close(slave)
        os.close(master)


COUNTED = """import os, signal, sys, time
from agent.startup import on_ending_signals, second_signal_ends
on_ending_signals(lambda *_: None)
signal.signal(signal.SIGUSR1, lambda *_: None)
second_signal_ends('world: at once', 130)
for s in (signal.SIGUSR1, signal.SIGUSR1, signal.SIGTERM):  # a world's SIGUSR1 (its logger gone) is no stop
    os.kill(os.getpid(), s)
time.sleep(0.5)
print('after one', flush=True)
os.kill(os.getpid(), signal.SIGINT)
time.sleep(10)
"""


def test_the_second_ending_signal_ends_at_once_and_other_handled_signals_do_not_count(env):
    p = subprocess.run([sys.executable, "-c", COUNTED], capture_output=True, text=True, env=env, cwd=ROOT,
                       timeout=60)
    assert (p.returncode, p.stdout, p.stderr) == (130, "after one\n", "world: at once\n")


def test_the_main_thread_s_stack_is_found_whichever_thread_the_signal_reached():
    """A dump of a logger whose SIGUSR2 reached a native (Rerun or Zenoh) thread: no thread is "Current thread".
    The USR2 tests asked for that mark, and failed about one run in two hundred."""
    from tests.procs import main_thread_stacks

    dump = ('Thread 0x00007f84058f96c0 (most recent call first):\n'
            '  File "/work/main/agent/startup.py", line 99 in count\n'
            '  File "/usr/lib/python3.11/threading.py", line 1002 in _bootstrap\n\n'
            'Thread 0x00007f8468a26b80 (most recent call first):\n'
            '  File "/work/main/viz/rerun_log.py", line 105 in __init__\n'
            '  File "/work/main/.venv/bin/vform", line 6 in <module>\n')
    assert main_thread_stacks(dump) == [['  File "/work/main/viz/rerun_log.py", line 105 in __init__',
                                         '  File "/work/main/.venv/bin/vform", line 6 in <module>']]
    current = dump.replace("Thread 0x00007f8468a26b80", "Current thread 0x00007f8468a26b80")
    assert main_thread_stacks(current) == main_thread_stacks(dump)
    assert main_thread_stacks(dump.split("\n\n")[0]) == []  # the main thread's stack not in it
