"""The static plots (viz/plot.py) and the recording: a robot that died is drawn as such, not in the leader's black;
a recording's events and disturbances read back as the run's summary has them."""

import json

import numpy as np
from matplotlib.patches import FancyArrow

from viz import plot


def test_a_dead_robot_is_a_cross_where_it_died_and_the_live_ones_arrows():
    """A dead robot was an arrow in the leader's black: a killed leader and its heir looked like two leaders."""
    plt = plot._pyplot()
    fig, ax = plt.subplots()
    pose = np.array([[0.0, 0.0, 0.0], [10.0, -5.0, 1.0], [-10.0, -5.0, 2.0]])
    plot._draw_swarm(ax, pose, [0, 3, 2], np.array([False, True, True]), [-1, -1, 1], 2.5)
    arrows = [p for p in ax.patches if isinstance(p, FancyArrow)]
    assert sorted(tuple(a.get_facecolor()[:3]) for a in arrows) == sorted(
        tuple(int(plot.ROLE_COLORS[r][k:k + 2], 16) / 255 for k in (1, 3, 5)) for r in (3, 2))
    crosses = [ln for ln in ax.lines if ln.get_marker() == "x"]
    assert len(crosses) == 1 and crosses[0].get_xydata().tolist() == [[0.0, 0.0]]
    assert crosses[0].get_color() == plot.DEAD_COLOR != plot.ROLE_COLORS[3]
    plt.close(fig)


def test_the_title_says_what_a_cross_is_only_when_someone_died():
    assert "died" not in plot.legend(None) and "died" not in plot.legend(np.array([True, True]))
    assert plot.legend(np.array([True, False])).endswith(", × = died")


def test_vform_sim_hands_its_plot_who_died(monkeypatch, tmp_path):
    """vform run's and vform report's plots had who was alive; vform sim's did not, so its dead were drawn alive."""
    from deploy.cli import main
    from tests.test_faults import FIVE

    drawn = {}
    monkeypatch.setattr(plot, "plot_trajectories", lambda trail, s, path, **kw: drawn.update(kw))
    scen = tmp_path / "five.toml"
    scen.write_text(FIVE)
    assert main(["sim", str(scen), "--kill", "2@3", "--duration", "6", "--plot", str(tmp_path / "k.png")]) == 0
    assert drawn["alive"].tolist() == [True, True, False, True, True]


def test_a_recording_draws_its_dead_faint_and_vform_report_reads_them_back_old_recordings_too(vform, env, tmp_path):
    """In the viewer a dead robot was opaque black, and the leader (20, 20, 20) is all but black. The report reads
    the run's events and disturbances back as its summary has them: a formation's event was logged at the tick it
    was told, 10 s late, and the report had neither."""
    import subprocess

    from tests.test_faults import FIVE
    from viz.colours import DEAD_RGBA, ROLE_RGB
    from viz.report import _alive_by_colour, _cells, read_recording, recorded_trail, report

    scen, rrd = tmp_path / "five.toml", tmp_path / "kill.rrd"
    scen.write_text(FIVE)
    out = subprocess.run([*vform, "sim", str(scen), "--kill", "2@30", "--kill-leader", "50", "--duration", "150",
                          "--record", str(rrd), "--json"], capture_output=True, text=True, env=env, timeout=120)
    summary = json.loads(out.stdout)
    chunks = read_recording(str(rrd))[0]
    _, parts, alive, _ = recorded_trail(chunks)
    assert alive.tolist() == [False, True, False, True, True]
    robots = _cells(chunks, "/world/robots", ("Points2D:colors",))
    colours = robots[max(robots)][1].tolist()  # at the last tick
    packed = [int.from_bytes(bytes(c), "big") for c in (DEAD_RGBA, (*ROLE_RGB[3], 255))]
    assert colours[0] == colours[2] == packed[0] and colours[int(np.flatnonzero(parts == 3)[0])] == packed[1]
    assert _alive_by_colour([0x000000FF, packed[0], packed[1]]).tolist() == [False, False, True]
    r = report(str(rrd))
    assert [e[1] for e in r["events"]] == ["formed", "died", "formed", "died", "leader", "formed"], r["events"]
    assert (r["events"], r["disturbances"]) == (summary["events"], summary["disturbances"])
    assert all(d["time_to_reform_s"] is not None for d in r["disturbances"])
    told = subprocess.run([*vform, "report", str(rrd)], capture_output=True, text=True, env=env, timeout=60).stdout
    assert "\nevents             0.2 s formed at 0.2 s (held 10 s)\n" in told
    assert "\n                   30.0 s robot 2 died (kill)\n" in told
    assert "disturbances       30.0 s robot 2 died (kill): re-formed after" in told


def test_a_title_too_long_for_the_figure_goes_on_two_lines():
    """With ", × = died" the title of obstacles' plot (7 in wide) was cut at both ends."""
    assert "\n" not in plot._title("obstacles", None)
    lines = plot._title("obstacles", np.array([True, False])).split("\n")
    assert len(lines) == 2 and max(map(len, lines)) <= plot.TITLE_CHARS and lines[1] == "× = died"


def test_snapshots_keep_their_title_and_axis_labels_inside_the_figure(monkeypatch, tmp_path):
    """One panel's figure (4.2 in wide) cut the title at both ends; a row of panels left the x axis label below the
    figure's foot (tight_layout and equal-aspect panels), and the saved image had it half."""
    from world.scenario import load_scenario

    plt = plot._pyplot()
    figs, close = [], plt.close
    monkeypatch.setattr(plt, "close", figs.append)
    pose = np.array([[0.0, 0.0, 1.5], [-5.0, -5.0, 1.5], [5.0, -5.0, 1.5]])
    for name, panels in (("obstacles", 1), ("turn", 2), ("turn", 3), ("turn", 4)):
        s = load_scenario(name)
        frame = ("t = 0 s", pose, np.array([3, 1, 2]), np.array([True, False, True]), np.array([-1, 0, 0]))
        plot.plot_snapshots([frame] * panels, s, str(tmp_path / f"{name}{panels}.png"), s.params.fov_rad, 30.0)
        fig = figs[-1]
        drawn = fig.get_tightbbox(fig.canvas.get_renderer())
        assert drawn.x0 >= 0 and drawn.y0 >= 0, (name, panels, drawn)
        assert drawn.x1 <= fig.get_figwidth() and drawn.y1 <= fig.get_figheight(), (name, panels, drawn)
        assert "died" in fig.get_suptitle()
        close(fig)


def test_vform_reports_times_as_the_ticks_have_them():
    """obstacles seed 0 formed at tick 1362 of 0.1 s: the report said 136.20000000000002."""
    from deploy.cli import _report_text

    told = _report_text({"sim_time_s": 1463 * 0.1, "formed_at_s": 1362 * 0.1, "ticks": 1463, "success": True,
                         "events": [[1362 * 0.1, "formed", "formed"]], "disturbances": [], "notes": ["x"]})
    assert told.split("\n") == ["sim_time_s         146.3", "formed_at_s        136.2", "ticks              1463",
                                 "success            True", "events             136.2 s formed", "disturbances       -"]
