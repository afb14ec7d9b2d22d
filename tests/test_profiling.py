"""The opt-in profile: off by default, a readable cProfile dump of the main thread's CPU when asked."""

import pstats

from agent.profiling import profiled


def _busy() -> int:
    return sum(i * i for i in range(200_000)) and 7


def test_no_profile_unless_asked(tmp_path, monkeypatch):
    monkeypatch.delenv("VFORM_PROFILE_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    assert profiled(_busy, "robot-3") == 7
    assert list(tmp_path.iterdir()) == []


def test_profile_dump_names_the_process_and_holds_its_functions(tmp_path, monkeypatch):
    monkeypatch.setenv("VFORM_PROFILE_DIR", str(tmp_path))
    assert profiled(_busy, "robot-3") == 7
    stats = pstats.Stats(str(tmp_path / "robot-3.prof"))
    assert any(func[2] == "_busy" for func in stats.stats)


def test_a_profile_folder_that_is_not_there_yet_is_made(tmp_path, monkeypatch):
    monkeypatch.setenv("VFORM_PROFILE_DIR", str(tmp_path / "new" / "deeper"))
    assert profiled(_busy, "world") == 7
    assert (tmp_path / "new" / "deeper" / "world.prof").is_file()


def test_a_callback_run_in_another_thread_is_profiled_there(tmp_path, monkeypatch):
    """A robot answers its frames in Zenoh's thread: the main thread's profile does not see decide there."""
    import threading

    from agent.profiling import CallbackProfile

    monkeypatch.setenv("VFORM_PROFILE_DIR", str(tmp_path))
    profile = CallbackProfile("robot-3-frames")
    wrapped, got = profile.wrap(lambda n: got.append(_busy() + n)), []
    worker = threading.Thread(target=lambda: [wrapped(i) for i in range(3)])
    worker.start()
    worker.join()
    profile.close()
    assert got == [7, 8, 9]
    stats = pstats.Stats(str(tmp_path / "robot-3-frames.prof"))
    assert [stats.stats[f][1] for f in stats.stats if f[2] == "_busy"] == [3]  # called 3 times


def test_a_profiled_run_holds_each_robots_decisions(vform, env, tmp_path):
    import subprocess

    from deploy.launcher import free_port

    out = subprocess.run([*vform, "run", "obstacles", "--duration", "2", "--no-record", "--listen",
                          f"tcp/127.0.0.1:{free_port()}", "--runs-dir", str(tmp_path), "--json"],
                         env={**env, "VFORM_PROFILE_DIR": str(tmp_path)}, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    stats = pstats.Stats(str(tmp_path / "robot-4-frames.prof"))
    assert [stats.stats[f][1] for f in stats.stats if f[2] == "decide"] == [21]  # ticks 0..20
    assert (tmp_path / "robot-4.prof").exists() and (tmp_path / "world.prof").exists()
