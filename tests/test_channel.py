"""Channel faults: broadcast loss and delay, sensor noise; seeded, and the same over Zenoh."""

import json
import math
import subprocess

import numpy as np
import pytest

from agent.wire import Broadcast
from deploy.launcher import free_port
from world.engine import run_inproc
from world.scenario import ScenarioError, load_scenario
from world.step import BroadcastTable, WorldConfig, WorldState, channel_generator, sense


def _crowd(channel):
    s = load_scenario("large").with_channel(channel)
    cfg = WorldConfig.from_scenario(s)
    rng = np.random.default_rng(0)
    n = 60
    pose = np.c_[rng.uniform(-20, 20, (n, 2)), rng.uniform(-math.pi, math.pi, n)]
    cfg = WorldConfig(**{**cfg.__dict__, "n": n})
    state = WorldState(0, 0.0, pose, np.ones(n, bool), np.zeros(n, bool), 0, math.inf)
    table = BroadcastTable(n)
    for i in range(n):
        table.put(Broadcast(i, float(pose[i, 2]), 1, 0.0, 1, 1.0, 0.0, 3, -1))
    return state, table, cfg


def test_broadcast_loss_drops_about_that_fraction_and_nothing_else():
    state, table, cfg = _crowd([])
    clean = sense(state, table, cfg, channel_generator(1))
    state, table, lossy_cfg = _crowd(["broadcast_loss=0.3"])
    lossy = sense(state, table, lossy_cfg, channel_generator(1))
    heard_clean = sum(len(o.inbox) for o in clean.values())
    heard_lossy = sum(len(o.inbox) for o in lossy.values())
    assert 0.65 < heard_lossy / heard_clean < 0.75
    for i in clean:  # geometry untouched, and only broadcasts of seen members arrive
        assert np.array_equal(clean[i].seen_id, lossy[i].seen_id)
        assert set(lossy[i].inbox.sender_id) <= set(clean[i].inbox.sender_id)
    state, table, all_lost = _crowd(["broadcast_loss=1"])
    assert all(len(o.inbox) == 0 for o in sense(state, table, all_lost, channel_generator(1)).values())


def test_noise_is_seeded_and_of_the_set_size():
    state, table, cfg = _crowd([])
    truth = sense(state, table, cfg, channel_generator(1))
    state, table, noisy_cfg = _crowd(["bearing_noise_deg=2", "range_noise_frac=0.05", "heading_noise_deg=1",
                                      "ranger_noise_m=0.1"])
    a = sense(state, table, noisy_cfg, channel_generator(1))
    b = sense(state, table, noisy_cfg, channel_generator(1))
    db = np.concatenate([np.degrees(np.angle(np.exp(1j * (a[i].seen_bearing_rad - truth[i].seen_bearing_rad))))
                         for i in a])
    dr = np.concatenate([a[i].seen_range_m / truth[i].seen_range_m - 1 for i in a])
    assert 1.8 < db.std() < 2.2 and 0.045 < dr.std() < 0.055
    assert all(-math.pi < x <= math.pi for i in a for x in a[i].seen_bearing_rad)
    assert all(np.array_equal(a[i].seen_bearing_rad, b[i].seen_bearing_rad) for i in a)  # seeded


def test_broadcast_delay_delivers_old_broadcasts():
    state, table, cfg = _crowd(["broadcast_delay_ticks=3"])
    n = cfg.n
    for tick in range(6):
        for i in range(n):
            table.put(Broadcast(i, 0.0, 1, 0.0, tick, 1.0, 0.0, 3, -1))  # the age field carries the tick here
        table.keep(3)
        frames = sense(state, table, cfg, channel_generator(0))
        ages = {int(a) for o in frames.values() for a in o.inbox.leader_age_ticks}
        assert ages == {max(0, tick - 3)}  # 3 ticks later than the undelayed relay


def test_bad_channel_values_are_named():
    with pytest.raises(ScenarioError, match="channel.bearing_noise_deg"):
        load_scenario("obstacles").with_channel(["bearing_noise_deg=-1"])
    with pytest.raises(ScenarioError, match="unknown key"):
        load_scenario("obstacles").with_channel(["wind=3"])


def test_lockstep_equals_inprocess_with_channel_faults(vform, env, tmp_path):
    faults = ["broadcast_loss=0.1", "bearing_noise_deg=1", "range_noise_frac=0.02"]
    port = free_port()
    cmd = [*vform, "run", "obstacles", "--seed", "2", "--duration", "30", "--listen", f"tcp/127.0.0.1:{port}",
           "--runs-dir", str(tmp_path), "--no-record", "--no-plot", "--json"]
    for f in faults:
        cmd += ["--channel", f]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=180)
    assert out.returncode == 0, out.stderr
    ref, _ = run_inproc(load_scenario("obstacles").with_channel(faults), 2, duration_s=30.0)
    clean, _ = run_inproc(load_scenario("obstacles"), 2, duration_s=30.0)
    assert json.loads(out.stdout)["final_poses"] == ref["final_poses"]
    assert ref["final_poses"] != clean["final_poses"]  # the faults did something


def test_a_ticks_broadcasts_put_at_once_are_those_put_one_at_a_time_and_every_inbox_holds_its_senders():
    """put_all writes the table a column at a time: it must leave what one put per robot leaves (a place past
    n - 1 relayed as n - 1, an unknown leader vector as NaN), and each robot's inbox (one fancy index of the
    table's blocks) must hold exactly the broadcasts of the members it sees, field for field."""
    rng = np.random.default_rng(3)
    n = 60  # _crowd's
    said = [Broadcast(i, float(rng.uniform(-3, 3)), int(rng.integers(0, 4)), float(rng.uniform(-3, 3)),
                      int(rng.integers(-1, 9)), float(rng.uniform(0, 2)), float(rng.uniform(-1, 1)),
                      int(rng.integers(1, 4)), int(rng.integers(-1, n)),
                      math.nan if i % 3 else float(rng.normal()), math.nan if i % 3 else float(rng.normal()),
                      int(rng.integers(-1, 2 * n)))
            for i in rng.permutation(n)[:45]]
    one, at_once = BroadcastTable(n), BroadcastTable(n)
    for b in said:
        one.put(b)
    at_once.put_all(said)
    for name, column in one.batch.__dict__.items():
        assert np.array_equal(column, getattr(at_once.batch, name), equal_nan=True), name
    assert np.array_equal(one.has, at_once.has) and at_once.has.sum() == 45
    assert at_once.batch.place.max() == n - 1
    state, _, cfg = _crowd([])
    frames = sense(state, at_once, cfg, channel_generator(0))
    by_id = {b.sender_id: b for b in said}
    checked = 0
    for o in frames.values():
        assert set(o.inbox.sender_id.tolist()) == set(o.seen_id.tolist()) & set(by_id)
        for k, sender in enumerate(o.inbox.sender_id.tolist()):
            b = by_id[sender]
            for name in ("heading_rad", "role", "leader_age_ticks", "v_mps", "state", "target_id", "leader_dx_m"):
                got, want = getattr(o.inbox, name)[k], getattr(b, name)
                assert got == want or (math.isnan(got) and math.isnan(want)), name
            checked += 1
    assert checked > 100
