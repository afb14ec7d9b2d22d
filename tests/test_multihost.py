"""Two hosts: the world in one network namespace, robots in another, over a veth pair.

The namespaces and their addresses are this test's own (created and removed here); it
needs root and iproute2, and is skipped without them.
"""

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

from tests.procs import pids_with

pytestmark = pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("ip"), reason="needs root and iproute2")


def sh(*cmd):
    subprocess.run(cmd, check=True, capture_output=True, timeout=30)


@pytest.fixture
def two_hosts():
    tag = uuid.uuid4().hex[:6]
    a, b = f"vfa{tag}", f"vfb{tag}"
    try:
        sh("ip", "netns", "add", a)
        sh("ip", "netns", "add", b)
        sh("ip", "link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        sh("ip", "link", "set", f"va{tag}", "netns", a)
        sh("ip", "link", "set", f"vb{tag}", "netns", b)
        sh("ip", "-n", a, "addr", "add", "10.201.0.1/24", "dev", f"va{tag}")
        sh("ip", "-n", b, "addr", "add", "10.201.0.2/24", "dev", f"vb{tag}")
        for ns, dev in ((a, f"va{tag}"), (b, f"vb{tag}")):
            sh("ip", "-n", ns, "link", "set", dev, "up")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
    except subprocess.CalledProcessError as exc:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.decode().strip()}")
    yield a, b, f"vb{tag}"
    for ns in (a, b):
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.mark.parametrize("scheme", ["tcp", "tls"])
def test_robots_on_another_host_equal_the_inprocess_run(env, tmp_path, two_hosts, scheme):
    """Also over TLS, with a certificate naming the world's address (vform certs --host), the robots started by
    one vform robots. Their host holds only the robots' own certificates (vform certs --robots), not the world's key,
    and only their own sign-in lines of the world's secret file."""
    a, b, _ = two_hosts
    run_id = f"mh{uuid.uuid4().hex[:6]}"
    summary = tmp_path / "summary.json"
    tls = []
    if scheme == "tls":
        import shutil

        from deploy.certs import make_certs

        make_certs(str(tmp_path / "tls"), ["10.201.0.1"], days=1, robots=list(range(7)))
        lines = ["swarm:pw", *(f"robot-{i}:p{i}" for i in range(7))]
        (tmp_path / "secret").write_text("\n".join(lines) + "\n")
        (tmp_path / "robots-secret").write_text("\n".join(lines[1:]) + "\n")
        tls = ["--tls", str(tmp_path / "tls"), "--secret-file", str(tmp_path / "secret")]
        for i in range(7):
            shutil.copytree(tmp_path / "tls" / f"robot-{i}", tmp_path / "robots-host" / f"robot-{i}")
    ep = f"{scheme}/10.201.0.1:7447"
    world = subprocess.Popen(["ip", "netns", "exec", a, sys.executable, "-m", "world", "obstacles", "--seed", "2",
                              "--duration", "20", "--listen", ep, "--run-id", run_id, *tls,
                              "--summary-out", str(summary), "--quiet"], env=env, stderr=subprocess.PIPE, text=True)
    if scheme == "tcp":
        robots = [subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-m", "agent", "--id", str(i),
                                    "--connect", ep, "--run-id", run_id], env=env,
                                   stderr=subprocess.DEVNULL) for i in range(7)]
    else:  # the seven from one command on their host
        robots = [subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-m", "deploy.cli", "robots", "0-6",
                                    "--runs-dir", str(tmp_path), "--", "--connect", ep, "--run-id", run_id,
                                    "--tls", str(tmp_path / "robots-host"), "--secret-file",
                                    str(tmp_path / "robots-secret")],
                                   env=env, stderr=subprocess.DEVNULL)]
    try:
        assert world.wait(timeout=120) == 0, world.stderr.read()
        assert all(r.wait(timeout=30) in (0, 4) for r in robots)
    finally:
        for p in (world, *robots):
            if p.poll() is None:
                p.kill()
                p.wait()
    from world.engine import run_inproc
    from world.scenario import load_scenario

    ref, _ = run_inproc(load_scenario("obstacles"), 2, duration_s=20.0)
    assert json.loads(summary.read_text())["final_poses"] == ref["final_poses"]
    assert not pids_with(run_id)


def test_robots_cut_off_by_the_network_for_longer_than_the_lease_rejoin(env, tmp_path, two_hosts):
    """Realtime: the robots' host loses its link for 3 s at 4 s of sim time. The world's lease (2 s) runs out
    and the robots are dead to it; each robot's own session drops its link and the world's token with it.
    They took that for the world's end and exited; with the link back, Zenoh reconnects them within the
    robots' 5 s world timeout and every one rejoins."""
    from deploy.launcher import sim_status
    from tests.procs import wait_until

    a, b, dev_b = two_hosts
    run_id = f"mh{uuid.uuid4().hex[:6]}"
    summary, status = tmp_path / "summary.json", tmp_path / "status.json"
    world = subprocess.Popen(["ip", "netns", "exec", a, sys.executable, "-m", "world", "obstacles", "--mode",
                              "realtime", "--duration", "15", "--run-past-formation", "--listen",
                              "tcp/10.201.0.1:7447", "--run-id", run_id, "--summary-out", str(summary),
                              "--status-out", str(status), "--quiet"], env=env, stderr=subprocess.PIPE, text=True)
    robots = [subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-m", "agent", "--id", str(i),
                                "--connect", "tcp/10.201.0.1:7447", "--run-id", run_id], env=env,
                               stderr=subprocess.PIPE, text=True) for i in range(7)]
    try:
        assert wait_until(lambda: sim_status(status)[0] >= 4.0, 120), "the run did not start"
        sh("ip", "-n", b, "link", "set", dev_b, "down")
        time.sleep(3.0)
        sh("ip", "-n", b, "link", "set", dev_b, "up")
        assert world.wait(timeout=120) == 0, world.stderr.read()
        logs = [r.communicate(timeout=30)[1] for r in robots]
    finally:
        for p in (world, *robots):
            if p.poll() is None:
                p.kill()
                p.wait()
    s = json.loads(summary.read_text())
    def robots_that(kind):  # events are [time, kind, "robot N ..."]
        return sorted(int(e[2].split()[1]) for e in s["events"] if e[1] == kind)

    assert robots_that("died") == robots_that("rejoined") == list(range(7)), s["events"]
    assert s["alive"] == 7 and s["sim_time_s"] >= 14.9
    assert all("and is back: rejoining" in log and "the world ended" in log for log in logs), logs
    assert [r.returncode for r in robots] == [4] * 7
    assert not pids_with(run_id)
