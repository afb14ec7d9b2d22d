"""--secret-file and --tls: how a process's access is read, checked and handed on (agent/access.py), and the
certificates vform certs makes (deploy/certs.py). The links themselves are tested with real processes in
test_process_swarm.py."""

import pytest

from agent.access import Access, read_tls_dir
from deploy.certs import make_certs, names_of


def test_vform_certs_names_the_hosts_and_loopback_keeps_the_key_private_and_replaces_nothing_unasked(tmp_path):
    folder = tmp_path / "tls"
    paths = make_certs(str(folder), ["world.lab", "10.0.0.5"], days=3)
    assert names_of(paths["cert.pem"]) == ["world.lab", "10.0.0.5", "localhost", "127.0.0.1", "::1"]
    assert paths["key.pem"].stat().st_mode & 0o777 == 0o600
    assert set(read_tls_dir(str(folder))) == {"ca.pem", "cert.pem", "key.pem"}
    before = paths["cert.pem"].read_bytes()
    with pytest.raises(FileExistsError, match="ca.pem.*--force"):
        make_certs(str(folder), [], days=3)
    assert paths["cert.pem"].read_bytes() == before
    make_certs(str(folder), [], days=3, force=True)
    assert paths["cert.pem"].read_bytes() != before and paths["key.pem"].stat().st_mode & 0o777 == 0o600


def test_a_tls_folder_s_faults_are_named_by_file(tmp_path):
    with pytest.raises(ValueError, match="not a folder.*vform certs"):
        read_tls_dir(str(tmp_path / "none"))
    make_certs(str(tmp_path), [], days=1)
    (tmp_path / "key.pem").unlink()
    with pytest.raises(ValueError, match="key.pem"):
        read_tls_dir(str(tmp_path))
    (tmp_path / "key.pem").write_text("not a key\n")
    with pytest.raises(ValueError, match="key.pem: not a PEM file"):
        read_tls_dir(str(tmp_path))


def test_endpoints_must_match_the_access(tmp_path):
    make_certs(str(tmp_path), [], days=1)
    tls = Access(tls_dir=str(tmp_path))
    tls.check_endpoints(["tls/127.0.0.1:7447"], "--listen")
    with pytest.raises(ValueError, match="--listen tcp/0.0.0.0:7447: with --tls"):
        tls.check_endpoints(["tls/127.0.0.1:7447", "tcp/0.0.0.0:7447"], "--listen")  # one plain link is a way in
    with pytest.raises(ValueError, match="--connect tls/h:1: a tls/ endpoint needs --tls"):
        Access().check_endpoints(["tls/h:1"], "--connect")
    assert tls.router()["transport/link/tls/enable_mtls"] == "true"  # the router asks for the client's certificate
    assert tls.client()["transport/link/tls/connect_certificate"] == f'"{tmp_path / "cert.pem"}"'


@pytest.mark.parametrize("entry", ["agent", "world", "viz"])
def test_each_process_takes_access_options_hands_them_on_and_refuses_a_mismatched_endpoint(entry, tmp_path, capsys):
    """What the launcher passes (Access.args) parses back to the same Access in each process, and a --tls process
    given a plain endpoint stops before any session opens, naming it."""
    import importlib

    from agent.access import access_of

    module = importlib.import_module(f"{entry}.process" if entry != "viz" else "viz.logger")
    secret = tmp_path / "secret"
    secret.write_text("swarm:pw\n")
    make_certs(str(tmp_path / "tls"), [], days=1)
    access = Access(str(secret), str(tmp_path / "tls"))
    base = {"agent": ["--id", "1"], "world": ["obstacles"], "viz": ["--save", str(tmp_path / "r.rrd")]}[entry]
    assert access_of(module.build_parser().parse_args([*base, *access.args()])) == access
    option = "--listen" if entry == "world" else "--connect"
    main = module._main if entry == "world" else module.main
    with pytest.raises(SystemExit) as stop:
        main([*base, *access.args(), option, "tcp/127.0.0.1:1"])
    assert stop.value.code == 2 and f"{option} tcp/127.0.0.1:1: with --tls" in capsys.readouterr().err


def test_the_secrets_others_can_read_are_named(tmp_path):
    """The world warns of each: a --secret-file, and a --tls folder's key.pem."""
    secret = tmp_path / "secret"
    secret.write_text("swarm:pw\n")
    secret.chmod(0o600)
    make_certs(str(tmp_path / "tls"), [], days=1)
    access = Access(str(secret), str(tmp_path / "tls"))
    assert access.unsafe_files() == []
    (tmp_path / "tls" / "key.pem").chmod(0o640)
    secret.chmod(0o604)
    assert access.unsafe_files() == [str(secret), str(tmp_path / "tls" / "key.pem")]


def test_the_world_names_what_in_a_tls_folder_would_fail_every_link_in_silence(tmp_path, capsys):
    """Certificates out of date, from two vform certs, a key not the certificate's: Zenoh's links would only time
    out. The world refuses to start, naming the file."""
    import datetime
    import shutil

    from agent.access import tls_problems
    from world.process import _main

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    make_certs(str(ours), [], days=2)
    make_certs(str(theirs), [], days=2)
    assert tls_problems(str(ours)) == []
    now = datetime.datetime.now(datetime.UTC)
    later = tls_problems(str(ours), now + datetime.timedelta(days=3))
    assert len(later) == 2 and all("expired on" in p and "--force" in p for p in later)
    assert "not valid before" in tls_problems(str(ours), now - datetime.timedelta(days=1))[0]
    shutil.copy(theirs / "key.pem", ours / "key.pem")
    assert tls_problems(str(ours)) == [f"{ours / 'key.pem'}: not the key of {ours / 'cert.pem'} (the two are from "
                                       "different vform certs)"]
    shutil.copy(theirs / "ca.pem", ours / "ca.pem")
    assert tls_problems(str(ours))[0].startswith(f"{ours / 'cert.pem'}: not signed by {ours / 'ca.pem'}")
    (ours / "cert.pem").write_text((ours / "key.pem").read_text())  # PEM, but a key
    assert tls_problems(str(ours)) == [f"{ours / 'cert.pem'}: not a certificate"]
    assert _main(["obstacles", "--tls", str(ours), "--listen", "tls/127.0.0.1:1"]) == 2
    assert f"world: error: {ours / 'cert.pem'}: not a certificate" in capsys.readouterr().err


def test_vform_certs_check_says_what_a_folder_names_and_what_the_world_would_refuse(tmp_path, capsys):
    import shutil

    from deploy.cli import main

    ours, theirs = tmp_path / "ours", tmp_path / "theirs"
    make_certs(str(ours), ["world.lab"], days=3)
    make_certs(str(theirs), [], days=3)
    assert main(["certs", str(ours), "--check"]) == 0
    out = capsys.readouterr()
    assert "names world.lab, localhost, 127.0.0.1, ::1" in out.out and "fine" in out.err
    shutil.copy(theirs / "ca.pem", ours / "ca.pem")
    assert main(["certs", str(ours), "--check"]) == 1
    assert f"problem: {ours / 'cert.pem'}: not signed by" in capsys.readouterr().out
    assert main(["certs", str(tmp_path / "none"), "--check"]) == 2
