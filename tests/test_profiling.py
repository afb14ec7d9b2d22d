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
