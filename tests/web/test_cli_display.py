"""`spiralpos display`: arguments, warnings and the app it builds (the server is not started)."""

from __future__ import annotations

import pytest

from spiralpos.cli.main import main

testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")


class _Sock:
    def __init__(self, port):
        self.port = port
        self.closed = False

    def getsockname(self):
        return ("0.0.0.0", self.port)

    def close(self):
        self.closed = True


@pytest.fixture
def served(monkeypatch):
    """Replace the socket and uvicorn by recorders: run() builds the app and hands it over."""
    calls = []
    monkeypatch.setattr("spiralpos.web.server.open_socket", lambda host, port: _Sock(port))
    monkeypatch.setattr(
        "spiralpos.web.server.serve_socket", lambda app, sock, host: calls.append((app, host, sock.port))
    )
    return calls


def test_defaults_loopback_no_control(served, capsys, pattern_dir):
    assert main(["display", "--pattern", str(pattern_dir), "--monitor", "fake"]) == 0
    ((app, host, port),) = served
    assert (host, port) == ("127.0.0.1", 8000)
    out, err = capsys.readouterr()
    assert "http://127.0.0.1:8000/" in out and "/monitor" in out and "1136 x 640" in out
    assert err == ""  # no warning on loopback
    with testclient.TestClient(app, base_url="http://127.0.0.1:8000") as c:
        assert c.get("/pattern.png").content == (pattern_dir / "pattern.png").read_bytes()
        assert c.post("/api/goto", json={"x_mm": 1, "y_mm": 1}).status_code == 404
        assert c.get("/", headers={"host": "evil.example"}).status_code == 400


def test_lan_host_keeps_the_host_check_and_needs_the_pairing_secret(served, capsys):
    import re

    from spiralpos.web.server import allowed_hosts

    assert (
        main(
            [
                "display",
                "--host",
                "0.0.0.0",
                "--port",
                "8123",
                "--monitor",
                "fake",
                "--allow-control",
                "--allowed-host",
                "rig.lab.example",
            ]
        )
        == 0
    )
    ((app, host, port),) = served
    assert (host, port) == ("0.0.0.0", 8123)
    out, err = capsys.readouterr()
    assert "warning: serving on 0.0.0.0" in err and "pairing secret" in err
    secret = re.search(r"/monitor#pair=([A-Za-z0-9_-]+)", out).group(1)
    assert len(secret) >= 16 and "0.0.0.0" not in out.split("monitor:")[1].split()[0]
    own = [h for h in allowed_hosts("0.0.0.0") if h not in ("localhost", "127.0.0.1", "[::1]")]
    goto = {"x_mm": 30, "y_mm": 20}
    for name in own[:1] + ["rig.lab.example"]:
        with testclient.TestClient(app, base_url=f"http://{name}:8123") as c:
            assert c.get("/").status_code == 200
            assert c.post("/api/goto", json=goto).status_code == 403  # not paired
            assert c.post("/api/goto", json=goto, headers={"x-spiralpos-pair": secret[:-1] + "x"}).status_code == 403
            r = c.post("/api/goto", json=goto, headers={"x-spiralpos-pair": secret})
            assert r.status_code in (200, 409)
            c.post("/api/halt", json={}, headers={"x-spiralpos-pair": secret})
    # the Host check stays on: a rebinding name with a matching Origin moved the stage before
    with testclient.TestClient(app, base_url="http://evil.example:8123") as c:
        r = c.post("/api/goto", json=goto, headers={"origin": "http://evil.example:8123", "x-spiralpos-pair": secret})
        assert r.status_code == 400


def test_a_port_in_use_and_an_unknown_host_are_one_line_exit_2(capsys):
    import socket

    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    try:
        port = busy.getsockname()[1]
        assert main(["display", "--monitor", "none", "--port", str(port)]) == 2
        assert main(["display", "--monitor", "none", "--host", "no-such-host.invalid"]) == 2
    finally:
        busy.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "can not listen" in err[0] and "can not resolve" in err[1]


def test_another_loopback_address_answers_to_itself(served):
    assert main(["display", "--host", "127.0.0.2", "--monitor", "none"]) == 0
    ((app, _, _),) = served
    with testclient.TestClient(app, base_url="http://127.0.0.2:8000") as c:
        assert c.get("/").status_code == 200  # it refused its own address before


def test_monitor_none_serves_the_pattern_only(served, capsys):
    assert main(["display", "--monitor", "none"]) == 0
    ((app, _, _),) = served
    assert "monitor:" not in capsys.readouterr().out
    with testclient.TestClient(app, base_url="http://127.0.0.1") as c:
        assert c.get("/").status_code == 200
        assert c.get("/api/state").status_code == 404


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["display", "--allow-hardware"], "--allow-control"),
        (["display", "--port", "70000"], "--port"),
    ],
)
def test_usage_errors_exit_2(served, capsys, argv, needle):
    assert main(argv) == 2
    assert needle in capsys.readouterr().err
    assert served == []


def test_bad_pattern_dir_exits_2(served, capsys, tmp_path):
    assert main(["display", "--pattern", str(tmp_path / "nowhere")]) == 2
    (tmp_path / "pattern.json").write_text("{not json")
    assert main(["display", "--pattern", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("spiralpos display: error:") == 2
    assert served == []


def test_the_command_serves(tmp_path):
    """`spiralpos display` as a user runs it: a real process on a free loopback port."""
    import os
    import socket
    import subprocess
    import sys
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "spiralpos.cli.main", "display", "--port", str(port), "--monitor", "none"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}/" in line
        deadline = time.monotonic() + 20
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/pattern.json", timeout=2) as r:
                    assert r.status == 200 and b'"spiralpos.pattern"' in r.read()
                break
            except OSError:
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise
                time.sleep(0.1)
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["display", "--daq", "Dev1"], "--camera"),
        (["display", "--camera", "0"], "real stage"),
        (["display", "--grbl", "/dev/null-x", "--monitor", "fake"], "--monitor"),
        (["display", "--monitor", "fake", "--faults"], "simulated rig"),
        (["display", "--daq", "Dev1", "--grbl", "/dev/ttyACM0"], None),
    ],
)
def test_hardware_arguments_are_checked_before_anything_opens(served, capsys, argv, needle):
    if needle is None:  # argparse: mutually exclusive
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
    else:
        assert main(argv) == 2
        assert needle in capsys.readouterr().err
    assert served == []


def test_a_real_stage_without_its_driver_is_one_error_line(served, capsys, tmp_path):
    import numpy as np

    from spiralpos.control import StageCalibration

    cal = tmp_path / "cal.json"
    StageCalibration(np.eye(2) / 4096.0, (19.25, 3.5), (0.0, 0.0)).save(cal)
    assert main(["display", "--daq", "Dev1", "--camera", str(tmp_path), "--calibration", str(cal)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("spiralpos display: error:") and err.count("\n") == 1
    assert served == []
