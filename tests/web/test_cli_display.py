"""`spiralpos display`: arguments, warnings and the app it builds (the server is not started)."""

from __future__ import annotations

import pytest

from spiralpos.cli.main import main

testclient = pytest.importorskip("starlette.testclient", reason="httpx is not installed")


@pytest.fixture
def served(monkeypatch):
    """Replace uvicorn by a recorder: run() builds the app and hands it over."""
    calls = []
    monkeypatch.setattr("spiralpos.web.server.serve", lambda app, host, port: calls.append((app, host, port)))
    return calls


def test_defaults_loopback_no_control(served, capsys, pattern_dir):
    assert main(["display", "--pattern", str(pattern_dir), "--monitor", "fake"]) == 0
    (app, host, port), = served
    assert (host, port) == ("127.0.0.1", 8000)
    out, err = capsys.readouterr()
    assert "http://127.0.0.1:8000/" in out and "/monitor" in out and "1136 x 640" in out
    assert err == ""    # no warning on loopback
    with testclient.TestClient(app, base_url="http://127.0.0.1:8000") as c:
        assert c.get("/pattern.png").content == (pattern_dir / "pattern.png").read_bytes()
        assert c.post("/api/goto", json={"x_mm": 1, "y_mm": 1}).status_code == 404
        assert c.get("/", headers={"host": "evil.example"}).status_code == 400


def test_lan_host_warns_and_accepts_its_address(served, capsys):
    assert main(["display", "--host", "0.0.0.0", "--port", "8123", "--monitor", "fake",
                 "--allow-control"]) == 0
    (app, host, port), = served
    assert (host, port) == ("0.0.0.0", 8123)
    err = capsys.readouterr().err
    assert "warning: serving on 0.0.0.0" in err and "move the simulated stage" in err
    with testclient.TestClient(app, base_url="http://192.0.2.5:8123") as c:
        assert c.get("/").status_code == 200
        assert c.post("/api/goto", json={"x_mm": 30, "y_mm": 20}).status_code == 200


def test_monitor_none_serves_the_pattern_only(served, capsys):
    assert main(["display", "--monitor", "none"]) == 0
    (app, _, _), = served
    assert "monitor:" not in capsys.readouterr().out
    with testclient.TestClient(app, base_url="http://127.0.0.1") as c:
        assert c.get("/").status_code == 200
        assert c.get("/api/state").status_code == 404


@pytest.mark.parametrize("argv,needle", [
    (["display", "--allow-hardware"], "--allow-control"),
    (["display", "--port", "70000"], "--port"),
])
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
    proc = subprocess.Popen([sys.executable, "-m", "spiralpos.cli.main", "display", "--port", str(port),
                             "--monitor", "none"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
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


@pytest.mark.parametrize("argv,needle", [
    (["display", "--daq", "Dev1"], "--camera"),
    (["display", "--camera", "0"], "real stage"),
    (["display", "--grbl", "/dev/null-x", "--monitor", "fake"], "--monitor"),
    (["display", "--monitor", "fake", "--faults"], "simulated rig"),
    (["display", "--daq", "Dev1", "--grbl", "/dev/ttyACM0"], None),
])
def test_hardware_arguments_are_checked_before_anything_opens(served, capsys, argv, needle):
    if needle is None:      # argparse: mutually exclusive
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
