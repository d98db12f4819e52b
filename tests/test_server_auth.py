"""Issue 12, case 3 over the network: `coopsim serve --credentials` (TLS server identity pinned by the
robots' CA, usrpwd robot passwords, message codes binding each robot id to its password, Zenoh ACL).
A spoofing peer (refused `forbidden` and counted), a wrong password and a squatting server get
nowhere; the legitimate robot is acked."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from test_server_zenoh import NAMES, _free_port, _stop, _wait
from test_server_zenoh import _serve as _serve_insecure

from coopsim.cli import main
from coopsim.server import RobotClient, Store, connect
from coopsim.server import messages as M
from coopsim.server.auth import (
    CredentialsError,
    acl,
    load_credentials,
    mac_key,
    sign,
    verify,
    write_local_credentials,
)

zenoh = pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

GROUND = NAMES[:4]


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp("pki")
    robots = {"atrvjr_0": "ground-secret", "blimp_0": "air-secret"}
    write_local_credentials(d, robots, name="server")
    write_local_credentials(d / "evil", robots, name="squatter")
    (d / "robots.toml").write_text((d / "server_robots.toml").read_text())
    (d / "wrong.txt").write_text("atrvjr_0:guess\n")
    (d / "wrong.toml").write_text('users = "wrong.txt"\nca_certificate = "server_ca.pem"\n')
    return d


def _serve(address, db, log, creds, *extra):
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "coopsim.cli", "serve", "--credentials", str(creds), "--listen", address]
    cmd += ["--db", str(db), "--feature-names", ",".join(NAMES), "--stats-every", "0", *extra]
    with open(log, "ab") as fh:
        return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT)


def _raw_session(address, user, password, ca):
    cfg = zenoh.Config()
    for k, v in {
        "mode": "peer",
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "connect/endpoints": [address],
        "transport/auth/usrpwd/user": user,
        "transport/auth/usrpwd/password": password,
        "transport/link/tls/root_ca_certificate": str(ca),
    }.items():
        cfg.insert_json5(k, json.dumps(v))
    return zenoh.open(cfg)


def _client(address, robot, creds, names=GROUND, kind="atrv_jr"):
    ep = connect(address, robot, credentials=creds)
    return ep, RobotClient(ep, robot, kind, names, resend_after_s=0.3)


@pytest.mark.slow
def test_credentials_bind_robot_ids_and_pin_the_server(tmp_path, pki):
    address = f"tls/127.0.0.1:{_free_port()}"
    db = tmp_path / "s.db"
    # no map fit (not needed here): on a loaded machine its worker delays the shutdown past _stop's 10 s
    proc = _serve(address, db, tmp_path / "serve.log", pki / "server.toml", "--min-observations", "100000")
    creds = load_credentials(pki / "robots.toml")
    try:
        ep, c = _client(address, "atrvjr_0", creds)
        assert ep.wait_for_server(30), (tmp_path / "serve.log").read_text()
        rng = np.random.default_rng(0)
        for i in range(20):
            c.add_observation(0.125 * i, rng.normal(size=4))
        assert _wait(lambda: c.unacked == 0, 30, c.step), (tmp_path / "serve.log").read_text()

        # a peer logged in as blimp_0 speaks for atrvjr_0, without a code or with its own: the server
        # refuses it `forbidden` before decoding and counts it
        spy = _raw_session(address, "blimp_0", "air-secret", pki / "server_ca.pem")
        pub = spy.declare_publisher("coopsim/up/atrvjr_0")
        fake = M.make_batch(
            "atrvjr_0", "atrv_jr", GROUND, range(20, 120), 10 + np.arange(100.0), np.zeros((100, 4))
        )
        hello = M.Hello("atrvjr_0", "blimp", NAMES[2:])
        own_key = mac_key("blimp_0", "air-secret")
        time.sleep(1.0)
        for _ in range(5):
            pub.put(M.encode(hello))
            pub.put(M.encode(fake), attachment=sign(own_key, M.encode(fake)))
            time.sleep(0.1)
        spy.close()

        # a robot with a wrong password never gets in
        bad_ep, bad = _client(address, "atrvjr_0", load_credentials(pki / "wrong.toml"))
        assert not bad_ep.wait_for_server(2.0)
        bad_ep.close()

        # the real robot goes on and is acked
        for i in range(20, 40):
            c.add_observation(0.125 * i + 100, rng.normal(size=4))
        assert _wait(lambda: c.unacked == 0, 30, c.step)
        assert _stop(proc) == 0
        stopped = [ln for ln in (tmp_path / "serve.log").read_text().splitlines() if "stopped:" in ln]
        assert "'forbidden': 10" in stopped[-1], stopped
        assert not c.stats.errors  # the refusals were not replied to the robot the spoofer named
        store = Store(db, NAMES)
        assert store.seqs_of("atrvjr_0") == list(range(40))  # none of the spoofed seqs 20..119 first
        assert store.robots()["atrvjr_0"].kind == "atrv_jr"  # the spoofed hello did not re-register it
        store.close()

        # a squatter on the port (its own certificate) during a restart: the robot never talks to it
        squat = _serve(address, tmp_path / "squat.db", tmp_path / "squat.log", pki / "evil" / "squatter.toml")
        try:
            assert "listening on" in _wait_log(tmp_path / "squat.log")
            for i in range(40, 60):
                c.add_observation(0.125 * i + 200, rng.normal(size=4))
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                c.step()
                time.sleep(0.02)
            assert c.unacked == 20 and not ep.server_matched()
        finally:
            _stop(squat, signal.SIGKILL)
        sq = Store(tmp_path / "squat.db", NAMES)
        assert sq.count_observations() == 0
        sq.close()
        c.close()
    finally:
        _stop(proc, signal.SIGKILL)


def _wait_log(path: Path, timeout: float = 30.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        text = path.read_text() if path.exists() else ""
        if "listening on" in text:
            return text
        time.sleep(0.1)
    return path.read_text()


def test_serve_needs_credentials_or_insecure(tmp_path, pki, capsys):
    port = _free_port()
    base = ["serve", "--db", str(tmp_path / "s.db"), "--feature-names", "a,b"]
    assert main([*base, "--listen", f"tcp/127.0.0.1:{port}"]) == 2
    assert "--credentials FILE" in capsys.readouterr().err
    assert main([*base, "--listen", f"tcp/127.0.0.1:{port}", "--credentials", str(pki / "server.toml")]) == 2
    assert "must be tls/" in capsys.readouterr().err
    assert not (tmp_path / "s.db").exists()


def test_insecure_mode_warns(tmp_path):
    address = f"tcp/127.0.0.1:{_free_port()}"
    proc = _serve_insecure(address, tmp_path / "s.db", tmp_path / "serve.log")
    try:
        text = _wait_log(tmp_path / "serve.log")
        assert "INSECURE" in text
    finally:
        _stop(proc, signal.SIGKILL)


def test_credentials_files_are_checked(tmp_path):
    (tmp_path / "u.txt").write_text("atrvjr_0:pw\n")
    cases = {
        'users = "nope.txt"\n': "users: no such file",
        'users = "u.txt"\nbogus = 1\n': "bogus: unknown key",
        "users = 3\n": "users: expected a file name",
        'users = "u.txt"\ncertificate = "x.pem\n': "invalid TOML",
    }
    for text, message in cases.items():
        (tmp_path / "c.toml").write_text(text)
        with pytest.raises(CredentialsError, match=message):
            load_credentials(tmp_path / "c.toml")
    (tmp_path / "u.txt").write_text("atrvjr_0:pw\natrvjr_0:again\n")
    (tmp_path / "c.toml").write_text('users = "u.txt"\n')
    with pytest.raises(CredentialsError, match="listed twice"):
        load_credentials(tmp_path / "c.toml")
    (tmp_path / "u.txt").write_text("a/b:pw\n")
    with pytest.raises(CredentialsError, match="line 1"):
        load_credentials(tmp_path / "c.toml")


def test_acl_allows_each_robot_only_its_own_keys():
    rules = acl(["atrvjr_0", "blimp_0"], "coopsim")
    assert rules["default_permission"] == "deny" and rules["enabled"]
    by_id = {r["id"]: r for r in rules["rules"]}
    pol = {p["subjects"][0]: p["rules"] for p in rules["policies"]}
    subj = {s["id"]: s["usernames"] for s in rules["subjects"]}
    for sid, users in subj.items():
        (robot,) = users
        puts = [
            k
            for rid in pol[sid]
            for k in by_id[rid]["key_exprs"]
            if "put" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]
        ]
        # puts under any robot's key reach the server, which checks the message code (below)
        assert puts == ["coopsim/up/*"]
        subs = [
            k
            for rid in pol[sid]
            for k in by_id[rid]["key_exprs"]
            if "declare_subscriber" in by_id[rid]["messages"] and "ingress" in by_id[rid]["flows"]
        ]
        assert sorted(subs) == sorted(
            ["coopsim/query/map", "coopsim/map", f"coopsim/up/{robot}", f"coopsim/down/{robot}"]
        )


def test_message_codes_bind_a_robot_id_to_its_password():
    key = mac_key("atrvjr_0", "ground-secret")
    data = b'{"type": "hello"}'
    code = sign(key, data)
    assert verify(key, data, code)
    assert not verify(key, data + b" ", code)  # another message
    assert not verify(mac_key("blimp_0", "ground-secret"), data, code)  # another robot, same password
    assert not verify(mac_key("atrvjr_0", "guess"), data, code)  # another password
    assert not verify(key, data, None) and not verify(key, data, code[:-1])
