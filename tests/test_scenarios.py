"""The in-process engine on the paper's scenarios, strict scenario files, and the sim CLI."""

import argparse
import json
import math
import re
import signal
import subprocess
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.geometry import wrap_angle
from agent.params import safety_coefficient
from world.engine import run_inproc
from world.scenario import ScenarioError, builtin_names, controller_toml, load_scenario, parse_scenario
from world.shapes import Circle, Rect

ROOT = Path(__file__).resolve().parent.parent

STRAIGHT = textwrap.dedent("""
    [scenario]
    name = "straight"
    robots = 3
    time_limit_s = 90.0
    [leader]
    x_m = 0.0
    y_m = 0.0
    heading_deg = 90.0
    [spawn]
    x_m = [-30.0, 30.0]
    y_m = [-30.0, 0.0]
    # a few metres off the two slots (behind-left and behind-right of the leader), headings off by 20 deg
    poses = [[-6.0, -5.5, 110.0], [3.0, -3.0, 70.0]]
""")


def turn_west(after_m: float) -> str:
    """A route leg for a scenario file: after after_m, turn west at 0.1 rad/s (at 1 m/s a quarter turn takes 15.7 s,
    and the heading is within 10 deg of west 14 s into it)."""
    return f"[[leader.route]]\nafter_m = {after_m}\nheading_deg = 180.0\nturn_rate_radps = 0.1\n"


# STRAIGHT settled after 10 m, and with a turn west after 40 m
STRAIGHT_SETTLED = STRAIGHT.replace("time_limit_s = 90.0", "time_limit_s = 250.0\nsettle_after_leader_m = 10.0")
STRAIGHT_TURN = STRAIGHT_SETTLED + turn_west(40.0)


def test_a_swarm_on_a_route_is_settled_only_once_its_leader_heads_along_the_last_leg():
    """STRAIGHT_TURN forms within 30 s; the run counts the formation only after the turn, not at 10 m (the V swings
    round in about 110 s: its slots turn at most 0.01 rad/s)."""
    plain, _ = run_inproc(parse_scenario(STRAIGHT_SETTLED, "straight.toml"), seed=0)
    turning, _ = run_inproc(parse_scenario(STRAIGHT_TURN, "straight.toml"), seed=0)
    assert plain["success"] and plain["settled_at_s"] < 15.0 and plain["formed_at_s"] < 30.0
    assert turning["success"] and 53.0 < turning["settled_at_s"] < 60.0
    assert turning["formed_at_s"] >= turning["settled_at_s"] and turning["first_formed_at_s"] < 30.0
    settled = [e for e in turning["events"] if e[1] == "settled"]
    assert len(settled) == 1 and "route's last leg" in settled[0][2]


def test_straight_line_forms_from_a_hand_placed_start():
    s = parse_scenario(STRAIGHT, "straight.toml")
    summary, _ = run_inproc(s, seed=0)
    assert summary["success"], summary
    assert summary["formed_at_s"] < 30.0
    assert summary["left"] == 1 and summary["right"] == 1
    assert summary["contacts"] == 0
    # the V is really there: each follower at l_d behind its target at +-130 deg
    p = {i: (x, y, a) for i, x, y, a in summary["final_poses"]}
    for i in (1, 2):
        dx, dy = p[i][0] - p[0][0], p[i][1] - p[0][1]
        assert math.hypot(dx, dy) == pytest.approx(6.0, abs=0.9)
        assert abs(abs(math.degrees(wrap_angle(math.atan2(dy, dx) - p[0][2]))) - 130.0) < 15.0


def test_a_follower_started_beyond_any_chain_of_r_links_is_counted_apart():
    """R = 30 m: (-6, -5.5) is 8 m from the leader; (3, -40) is 40 m from it and 35 m from the other."""
    apart = STRAIGHT.replace("[3.0, -3.0, 70.0]", "[3.0, -40.0, 70.0]")
    assert run_inproc(parse_scenario(STRAIGHT, "s.toml"), 0, duration_s=1.0)[0]["start_apart"] == 0
    assert run_inproc(parse_scenario(apart, "s.toml"), 0, duration_s=1.0)[0]["start_apart"] == 1
    chain = apart.replace("[-6.0, -5.5, 110.0]", "[-6.0, -22.0, 110.0]")  # 23 m and 20 m: linked through it
    assert run_inproc(parse_scenario(chain, "s.toml"), 0, duration_s=1.0)[0]["start_apart"] == 0


def _obstacles_summary(seed: int) -> dict:
    return run_inproc(load_scenario("obstacles"), seed)[0]


def test_obstacles_forms_for_most_seeds_without_contacts():
    """Measured rate on seeds 0-5 (see README for the 20-seed figure): at least 4 of 6 form,
    and every run that forms has zero contacts. The six runs go on both cores (one after another, this was the
    suite's slowest test)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(_obstacles_summary, range(6)))
    ok = [r for r in results if r["success"]]
    assert len(ok) >= 4, [(r["seed"], r["in_slot"]) for r in results]
    assert all(r["contacts"] == 0 for r in ok)
    assert all(r["formed_at_s"] >= r["settled_at_s"] for r in ok)  # re-formed after the obstacles


def test_the_default_forms_obstacles_with_each_rank_one_past_its_targets():
    """By default (`ranked`) a follower's place is its rank along its arm, counted from where the members it
    sees are, not from the targets; once the V stands the two agree: each rank is one past its target's (the
    leader 0), and each arm's ranks are 1, 2, ... with none twice."""
    last = {}
    summary, _ = run_inproc(load_scenario("obstacles"), 0,
                            on_tick=lambda state, table, *rest: last.update(batch=table.batch, leader=state.leader))
    assert summary["success"] and summary["contacts"] == 0, summary
    b, leader = last["batch"], last["leader"]
    assert b.place[leader] == 0
    followers = [i for i in range(len(b.place)) if i != leader]
    assert all(b.place[i] == b.place[b.target_id[i]] + 1 for i in followers), (b.place, b.target_id)
    for role in set(b.role[followers]):
        arm = sorted(b.place[i] for i in followers if b.role[i] == role)
        assert arm == list(range(1, len(arm) + 1)), arm


def test_same_seed_same_run_other_seed_other_run():
    s = load_scenario("obstacles")
    a, _ = run_inproc(s, 3, duration_s=40.0)
    b, _ = run_inproc(s, 3, duration_s=40.0)
    c, _ = run_inproc(s, 4, duration_s=40.0)
    assert a["final_poses"] == b["final_poses"]
    assert a["final_poses"] != c["final_poses"]


def test_builtin_scenarios_load_and_satisfy_eq18():
    assert builtin_names() == ["large", "obstacles", "turn"]
    for name, robots in (("obstacles", 7), ("turn", 31), ("large", 201)):
        s = load_scenario(name)
        assert s.robots == robots
        assert safety_coefficient(s.params) > 1.0


def test_obstacle_layout_is_the_designed_one():
    """DESIGN section 4: at least four obstacles 4-8 m across in y in [-20, 30], gaps >= 2 d_s."""
    s = load_scenario("obstacles")
    assert len(s.obstacles) >= 4
    boxes = []
    for o in s.obstacles:
        if isinstance(o, Circle):
            size = 2 * o.radius_m
            boxes.append(("c", o))
            assert -20 <= o.y_m - o.radius_m and o.y_m + o.radius_m <= 30
        else:
            size = max(o.x_max_m - o.x_min_m, o.y_max_m - o.y_min_m)
            boxes.append(("r", o))
            assert -20 <= o.y_min_m and o.y_max_m <= 30
        assert 4.0 <= size <= 8.0
    # gap between two shapes, sampled on their outlines (good to a few cm)
    def outline(o):
        if isinstance(o, Circle):
            t = np.linspace(0, 2 * np.pi, 400)
            return np.c_[o.x_m + o.radius_m * np.cos(t), o.y_m + o.radius_m * np.sin(t)]
        assert isinstance(o, Rect)
        xs = np.linspace(o.x_min_m, o.x_max_m, 100)
        ys = np.linspace(o.y_min_m, o.y_max_m, 100)
        return np.r_[np.c_[xs, np.full(100, o.y_min_m)], np.c_[xs, np.full(100, o.y_max_m)],
                     np.c_[np.full(100, o.x_min_m), ys], np.c_[np.full(100, o.x_max_m), ys]]
    pts = [outline(o) for _, o in boxes]
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            gap = np.min(np.hypot(pts[i][:, None, 0] - pts[j][None, :, 0], pts[i][:, None, 1] - pts[j][None, :, 1]))
            assert gap >= 2 * s.params.safe_distance_m - 0.1


MINIMAL = "[scenario]\nname='x'\nrobots=3\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n"  # the least a file needs


@pytest.mark.parametrize("text,needle", [
    ("[scenario]\nname='x'\nrobots=3\nspeed=1\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n",
     "scenario.speed: unknown key"),
    ("[scenario]\nname='x'\nrobots=1\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n", "scenario.robots"),
    ("[scenario]\nname='x'\nrobots=3\n[leader]\n[spawn]\nx_m=[1,0]\ny_m=[0,1]\n", "spawn.x_m"),
    ("[scenario]\nname='x'\nrobots=3\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n[controller]\nv_max_mps=3.0\n"
     "omega_max_radps=0.5\n", "Eq. (18)"),
    ("[scenario]\nname='x'\nrobots=3\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n[[obstacles]]\nkind='cone'\n",
     "obstacles[0].kind"),
    ("[scenario]\nname='x'\nrobots=3\n[leader]\nheading_deg='north'\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n",
     "leader.heading_deg"),
    ("[scenario\n", "not valid TOML"),
])
def test_bad_scenarios_name_the_file_and_key(text, needle):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(text, "my.toml")
    assert str(exc.value).startswith("my.toml") and needle in str(exc.value)


def test_variants_joined_by_plus_apply_together_and_clash_by_name():
    both = load_scenario("turn").with_variant("briefed+balanced")
    assert both.params.mission_brief and both.params.role_rule == "track" and both.variant == "briefed+balanced"
    assert not load_scenario("turn").with_variant("balanced").params.mission_brief
    with pytest.raises(ScenarioError, match="set search differently"):  # both set the search
        load_scenario("turn").with_variant("spiral+sweeping")
    # a base comes first, and the parts after it override it
    classic_chasing = load_scenario("turn").with_variant("classic+chasing").params
    assert classic_chasing.catchup_predict_s == math.inf and classic_chasing.rendezvous == "apex"
    assert load_scenario("turn").with_variant("paper+spiral").params.search == "spiral"
    # the stored runs' names: ranked is the default's part, abreast the default before it, chained the one before
    # that, and classic and paper are chained too
    turn = load_scenario("turn")
    assert turn.with_variant("ranked").params == turn.params
    assert {turn.with_variant(v).params.far_goal for v in ("chained", "classic", "paper")} == {"target"}
    assert {turn.with_variant(v).params.ahead_margin_m for v in ("abreast", "chained", "classic", "paper")} == {0.5}
    assert replace(turn.with_variant("abreast").params, ahead_margin_m=turn.params.ahead_margin_m) == turn.params
    assert turn.with_variant("classic+ranked").params.far_goal == "rank"
    with pytest.raises(ScenarioError, match="'classic' is a base"):
        load_scenario("turn").with_variant("chasing+classic")
    with pytest.raises(ScenarioError, match="'nope'"):
        load_scenario("turn").with_variant("briefed+nope")


def test_unknown_scenario_and_missing_file():
    with pytest.raises(ScenarioError, match="unknown scenario 'nope'"):
        load_scenario("nope")
    with pytest.raises(ScenarioError, match="missing.toml"):
        load_scenario("missing.toml")


def test_sim_cli_json_is_one_object_with_the_summary_keys(vform, env):
    out = subprocess.run([*vform, "sim", "obstacles", "--seed", "2", "--duration", "5", "--json"],
                         capture_output=True, text=True, env=env, timeout=120, check=True)
    obj = json.loads(out.stdout)  # exactly one object: any extra output fails this
    for key in ("scenario", "seed", "robots", "mode", "success", "formed_at_s", "sim_time_s", "dt_s", "wall_time_s",
                "robot_steps_per_s", "contacts", "min_separation_m", "left", "right", "alive", "final_poses"):
        assert key in obj
    assert obj["mode"] == "inproc" and obj["seed"] == 2 and obj["sim_time_s"] == pytest.approx(5.0)
    assert len(obj["final_poses"]) == 7 and len(obj["final_poses"][0]) == 4
    assert sum(obj["out_of_slot"].values()) == obj["alive"] - 1 - obj["in_slot"] > 0  # 5 s in: not formed yet
    # what made it: the code as vform stats knows it, the command to run it again
    from world.fingerprint import code_fingerprint

    assert obj["code"] == code_fingerprint() and obj["scenario_id"] == "obstacles"
    assert obj["command"] == "vform sim obstacles --seed 2 --duration 5 --json"


def test_sim_trace_says_who_is_in_slot_every_so_often_and_keeps_stdout_clean(vform, env):
    out = subprocess.run([*vform, "sim", "obstacles", "--seed", "2", "--duration", "10", "--trace", "5", "--json"],
                         capture_output=True, text=True, env=env, timeout=120, check=True)
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("t ")]
    assert [ln.split()[1] for ln in lines] == ["0.0", "5.0", "10.0"], out.stderr
    assert all("in slot" in ln and "/6" in ln and "S2" in ln for ln in lines)
    assert "out:" in lines[0]  # nobody is in slot at power-on
    json.loads(out.stdout)
    bad = subprocess.run([*vform, "sim", "obstacles", "--trace", "-1"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert bad.returncode != 0 and "--trace" in bad.stderr


def test_sim_ctrl_c_ends_at_the_tick_and_keeps_the_summary_and_plot_so_far(vform, env, tmp_path):
    plot = tmp_path / "so-far.png"
    p = subprocess.Popen([*vform, "sim", "turn", "--seed", "1", "--trace", "1", "--json", "--plot", str(plot)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in p.stderr:  # the trace's line at t = 2 s: the run is under way
        if line.split()[:2] == ["t", "2.0"]:
            break
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130, stderr
    obj = json.loads(stdout)
    assert obj["interrupted"] and 2.0 <= obj["sim_time_s"] < 800 and not obj["success"]
    assert len(obj["final_poses"]) == 31 and "interrupted at t = " in stderr
    assert plot.stat().st_size > 0


def test_sim_cli_bad_input_exits_nonzero_naming_it(vform, env, tmp_path):
    out = subprocess.run([*vform, "sim", "nope"], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2 and "nope" in out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nname='x'\nrobots=3\nfoo=1\n[leader]\n[spawn]\nx_m=[0,1]\ny_m=[0,1]\n")
    out = subprocess.run([*vform, "sim", str(bad)], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2 and "bad.toml" in out.stderr and "scenario.foo" in out.stderr
    out = subprocess.run([*vform, "sim", "obstacles", "--radius", "-3"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 2 and "--radius" in out.stderr
    out = subprocess.run([*vform, "sim", "obstacles", "--variant", "bogus"], capture_output=True, text=True, env=env,
                         timeout=60)
    assert out.returncode == 2 and "bogus" in out.stderr and "briefed" in out.stderr
    out = subprocess.run([*vform, "sim", "obstacles", "--set", "fov_deg=400"], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 2 and "--set" in out.stderr and "fov must lie in (0, 360]" in out.stderr


def test_controller_section_takes_booleans_strings_and_inf_where_they_mean_something():
    """Every variant can be written in a file: [controller] with the variant's parameters gives its params."""
    head = MINIMAL + "[controller]\n"
    s = parse_scenario(head + "mission_brief = true\nleader_yields = false\nrole_rule = 'track'\n"
                       "catchup_predict_s = inf\ncatchup_speed_factor = 2.0\n", "my.toml")
    p = s.params
    assert p.mission_brief is True and p.leader_yields is False and p.role_rule == "track"
    assert p.catchup_predict_s == math.inf and p.catchup_speed_factor == 2.0
    assert p == parse_scenario(head, "my.toml").with_variant("briefed+swerving+balanced+chasing").params
    for line, needle in (("mission_brief = 1", "controller.mission_brief: must be true or false"),
                         ("catchup_speed_factor = inf", "controller.catchup_speed_factor: must be finite"),
                         ("catchup_predict_s = -inf", "controller.catchup_predict_s"),
                         ("catchup_predict_s = -5.0", "catchup_predict_s must be >= 0 (got -5.0)"),
                         ("ranger_count = true", "controller.ranger_count: must be an integer")):
        with pytest.raises(ScenarioError, match=re.escape(needle)):
            parse_scenario(head + line + "\n", "my.toml")


def test_set_gives_a_file_s_controller_values_after_the_variant_and_names_them_in_its_label():
    """--set KEY=VALUE is a [controller] line from the command line: the same keys, units and checks."""
    head = MINIMAL + "[controller]\n"
    filed = parse_scenario(head + "fov_deg = 180.0\nfar_goal = 'place'\nleader_yields = false\n"
                           "catchup_predict_s = inf\nvfh_window = 2\n", "my.toml")
    s = parse_scenario(MINIMAL, "my.toml").with_variant("default").with_settings(
        ["leader_yields=false", "fov_deg=180", "far_goal=place", "catchup_predict_s=inf", "vfh_window=2"])
    assert s.params == filed.params and math.isclose(s.params.fov_rad, math.pi)
    # sorted by key, 180 written as the float it is: one experiment, one label
    assert s.variant == "default catchup_predict_s=inf far_goal=place fov_deg=180.0 leader_yields=false vfh_window=2"
    assert parse_scenario(MINIMAL, "x").with_settings(["fov_deg=180.0"]).variant == "default fov_deg=180.0"
    # after the variant: what is set wins over what the variant sets
    assert load_scenario("turn").with_variant("chained").with_settings(["far_goal=rank"]).params.far_goal == "rank"
    assert load_scenario("turn").with_settings([]) == load_scenario("turn")
    for items, needle in ((["fov_deg"], "--set 'fov_deg': expected KEY=VALUE"),
                          (["=3"], "expected KEY=VALUE"), (["fov_deg="], "expected KEY=VALUE"),
                          (["wind=3"], "--set: controller.wind: unknown key"),
                          (["fov_rad=1"], "controller.fov_rad: unknown key"),  # the file's name, in degrees
                          (["fov_deg=wide"], "controller.fov_deg: must be a number, got 'wide'"),
                          (["vfh_window=1.5"], "controller.vfh_window: must be an integer"),
                          (["fov_deg=400"], "fov must lie in (0, 360] degrees"),
                          (["far_goal=apex"], "far_goal must be 'target', 'place' or 'rank' (got 'apex')"),
                          (["fov_deg=180", "fov_deg=200"], "--set fov_deg: given twice")):
        with pytest.raises(ScenarioError, match=re.escape(needle)):
            load_scenario("obstacles").with_settings(items)


def test_scenarios_params_prints_a_controller_section_that_reads_back_to_the_defaults(vform, env, tmp_path):
    out = subprocess.run([*vform, "scenarios", "--params"], capture_output=True, text=True, env=env, timeout=60,
                         check=True).stdout
    head = MINIMAL
    assert parse_scenario(head + out, "p.toml").params == parse_scenario(head, "p.toml").params
    chasing = parse_scenario(head, "p.toml").with_variant("paper+chasing+briefed").params
    assert parse_scenario(head + controller_toml(chasing), "p.toml").params == chasing
    shown = subprocess.run([*vform, "scenarios", "--show", "turn"], capture_output=True, text=True, env=env,
                           timeout=60, check=True).stdout
    (tmp_path / "t.toml").write_text(shown)
    assert load_scenario(str(tmp_path / "t.toml")).params == load_scenario("turn").params
    bad = subprocess.run([*vform, "scenarios", "--show", "nope"], capture_output=True, text=True, env=env, timeout=60)
    assert bad.returncode == 2 and "'nope'" in bad.stderr


def test_docs_scenarios_names_every_key_a_file_may_hold():
    import world.scenario as sc

    text = (Path(__file__).parent.parent / "docs" / "scenarios.md").read_text()
    keys = (sc._SECTIONS | sc._SCENARIO_KEYS | sc._LEADER_KEYS | sc._LEG_KEYS | sc._SPAWN_KEYS | sc._ARENA_KEYS
            | sc._CIRCLE_KEYS | sc._RECT_KEYS | sc.CHANNEL_KEYS | sc._CONTROLLER_MAY_BE_INF | set(sc._CONTROLLER_DEG))
    missing = sorted(k for k in keys if f"`{k}`" not in text and f"[{k}]" not in text and f"[[{k}]]" not in text)
    assert not missing, f"docs/scenarios.md does not name {missing}"


@pytest.mark.parametrize("parser, argv, option", [
    ("deploy.cli", ["sim", "obstacles", "--duration", "-5"], "--duration"),
    ("deploy.cli", ["run", "obstacles", "--duration", "nan"], "--duration"),
    ("deploy.cli", ["run", "obstacles", "--tick-timeout", "0"], "--tick-timeout"),
    ("world.process", ["obstacles", "--wait-robots", "-1"], "--wait-robots"),
    ("agent.process", ["--id", "1", "--watchdog", "inf"], "--watchdog"),
])
def test_a_time_that_is_not_a_positive_number_of_seconds_is_refused_naming_the_option(parser, argv, option, capsys):
    _assert_refused(parser, argv, f"argument {option}: must be > 0 seconds", capsys)


@pytest.mark.parametrize("parser, argv, message", [
    ("deploy.cli", ["sim", "obstacles", "--seed", "-1"], "argument --seed: must be >= 0"),
    ("world.process", ["obstacles", "--seed", "-3"], "argument --seed: must be >= 0"),
    ("deploy.cli", ["stats", "obstacles", "--seeds", "0"], "argument --seeds: must be >= 1"),
    ("deploy.cli", ["stats", "obstacles", "--seed-start", "-1"], "argument --seed-start: must be >= 0"),
    ("deploy.cli", ["stats", "obstacles", "--workers", "0"], "argument --workers: must be >= 1"),
    ("deploy.cli", ["run", "obstacles", "--seed", "x"], "argument --seed: not an integer: 'x'"),
    ("agent.process", ["--id", "-1"], "argument --id: must be >= 0"),  # it waited for a world, which refuses it
])
def test_a_seed_or_count_out_of_range_is_refused_naming_the_option(parser, argv, message, capsys):
    _assert_refused(parser, argv, message, capsys)


@pytest.mark.parametrize("parser, argv, message", [
    # inf was run, and the summary's JSON said "sensing_radius_m": Infinity
    ("deploy.cli", ["sim", "obstacles", "--radius", "inf"], "argument --radius: must be a finite number of metres > 0"),
    ("deploy.cli", ["run", "obstacles", "--radius", "0"], "argument --radius: must be a finite number of metres > 0"),
    ("deploy.cli", ["stats", "large", "--radius", "nan"], "argument --radius: must be a finite number of metres > 0"),
    ("world.process", ["large", "--radius", "-5"], "argument --radius: must be a finite number of metres > 0"),
    # a chunk of the run's Zenoh keys and its folder's name: '../x' made a folder outside runs/, 'a*b' a Zenoh error
    ("deploy.cli", ["run", "obstacles", "--run-id", "../x"], "argument --run-id: '../x': a run id is up to 100"),
    ("world.process", ["obstacles", "--run-id", "a*b"], "argument --run-id: 'a*b': a run id"),
    ("agent.process", ["--id", "1", "--run-id", "a/b"], "argument --run-id: 'a/b': a run id"),
    ("viz.logger", ["--run-id", "a#b"], "argument --run-id: 'a#b': a run id"),
    ("deploy.cli", ["stats", "obstacles", "--results", "."], "argument --results: '.' is a folder, not a file"),
    # a viewer's port: 0 made its address end in :0, 99999 was the viewer's own error
    ("deploy.cli", ["view", "--live", "--port", "99999"], "argument --port: a port is 1..65535 (got 99999)"),
    ("deploy.cli", ["view", "x.rrd", "--web-port", "0"], "argument --web-port: must be >= 1 (got 0)"),
    # the world's files: a traceback at the run's end
    ("world.process", ["obstacles", "--summary-out", "/nope/s.json"], "argument --summary-out: cannot write /nope"),
    ("world.process", ["obstacles", "--trail-out", "/nope/t.npz"], "argument --trail-out: cannot write /nope"),
    ("deploy.cli", ["stats", "obstacles", "--results", "README.md/r.jsonl"],
     "argument --results: cannot make the folder of README.md/r.jsonl"),
])
def test_a_radius_run_id_or_results_file_that_cannot_be_is_refused_naming_the_option(parser, argv, message, capsys,
                                                                                      monkeypatch):
    monkeypatch.chdir(ROOT)
    _assert_refused(parser, argv, message, capsys)


def test_a_run_id_of_letters_digits_and_punctuation_is_taken():
    from agent.argtypes import run_id_arg

    for ok in ("default", "20261224-040101-25715", "bench-lockstep-turn-7447", "a.b_c", "x" * 100):
        assert run_id_arg(ok) == ok
    for bad in ("", ".", "..", "-x", "x" * 101, "a b", "a$b", "a?b"):
        with pytest.raises(argparse.ArgumentTypeError):
            run_id_arg(bad)


def test_at_without_snapshots_is_refused_before_the_run(vform, env):
    """It was ignored: the run went on and drew nothing."""
    for argv in (["sim", "obstacles", "--at", "5"], ["report", "none.rrd", "--at", "5"]):
        out = subprocess.run([*vform, *argv], capture_output=True, text=True, env=env, timeout=60)
        assert out.returncode == 2 and out.stdout == "", out.stderr
        assert "--at: the moments of --snapshots FILE.png, and no --snapshots is given" in out.stderr


def _assert_refused(parser: str, argv: list[str], message: str, capsys) -> None:
    import importlib

    with pytest.raises(SystemExit) as exc:
        importlib.import_module(parser).build_parser().parse_args(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err
