"""The real server (uvicorn in a thread): raw-socket path traversal, event stream, frames."""

from __future__ import annotations

import json
import socket
import time

import pytest

from spiralpos.web.app import WebOptions, create_app
from spiralpos.web.server import ServerThread, host_warning, is_loopback

from ._support import make_fake

# What must never come back: our own source, the secret beside the pattern, system files.
LEAKS = (b"def create_app", b"import ", b"root:x:0:0", b"TOP-SECRET")


@pytest.fixture(scope="module")
def server(asset, pattern_dir):
    (pattern_dir / "secret.txt").write_text("TOP-SECRET\n")  # must stay unreachable
    src = make_fake(asset, rate_hz=20.0)
    app = create_app(asset, source=src, options=WebOptions(allow_control=True))
    with ServerThread(app) as srv:
        yield srv, src


def raw_get(port: int, target: str, host: str = "127.0.0.1") -> tuple[int, bytes]:
    """One HTTP/1.1 GET with the request target sent exactly as given (no client normalising)."""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(f"GET {target} HTTP/1.1\r\nHost: {host}:{port}\r\nConnection: close\r\n\r\n".encode())
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, body = data.partition(b"\r\n\r\n")
    return int(head.split(b" ", 2)[1]), body


TRAVERSALS = [
    "/static/../app.py",
    "/static/..%2fapp.py",
    "/static/..%2Fapp.py",
    "/static/%2e%2e/app.py",
    "/static/%2e%2e%2fapp.py",
    "/static/%252e%252e%252fapp.py",
    "/static/..%5capp.py",
    "/static/..\\app.py",
    "/static/....//app.py",
    "/static//etc/passwd",
    "/static/%2fetc%2fpasswd",
    "/static/../../../../../../etc/passwd",
    "/../../../../etc/passwd",
    "/%2e%2e/%2e%2e/etc/passwd",
    "/static/display.html%00.png",
    "/static/.",
    "/static/..",
    "/static/",
    "/static/__init__.py",
    "/app.py",
    "/spiralpos/web/app.py",
    "/web/app.py",
    "/secret.txt",
    "/pattern.png/../secret.txt",
    "/pattern.png%2f..%2fsecret.txt",
    "/static/..%2f..%2f..%2fsecret.txt",
    "/pattern.json/..%2fsecret.txt",
    "//etc/passwd",
    "/static/%c0%ae%c0%ae/app.py",
    "/./static/../app.py",
    "/etc/passwd",
]


@pytest.mark.parametrize("target", TRAVERSALS)
def test_path_traversal_finds_nothing(server, target):
    srv, _ = server
    status, body = raw_get(srv.port, target)
    assert status in (400, 404), (target, status)
    assert not any(leak in body for leak in LEAKS), target


def test_raw_requests_reach_the_real_files(server):
    srv, _ = server
    status, body = raw_get(srv.port, "/static/display.js")
    assert status == 200 and b"devicePixelRatio" in body
    assert raw_get(srv.port, "/", host="evil.example")[0] == 400


def read_events(port: int, n: int, timeout_s: float = 10.0) -> list[dict]:
    """The first n `update` events of /api/events, parsed."""
    import httpx

    out, event, data = [], None, []
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=timeout_s) as c:
        with c.stream("GET", "/api/events") as r:
            assert r.status_code == 200
            assert r.headers["content-type"].startswith("text/event-stream")
            for line in r.iter_lines():
                if line.startswith("event:"):
                    event = line.split(":", 1)[1].strip()
                elif line.startswith("data:"):
                    data.append(line.split(":", 1)[1].strip())
                elif line == "" and event:
                    if event == "update":
                        out.append(json.loads("\n".join(data)))
                    event, data = None, []
                    if len(out) == n:
                        break
    return out


def test_event_stream_pushes_updates_at_the_source_rate(server):
    pytest.importorskip("httpx")
    srv, src = server
    ev = read_events(srv.port, 5)
    seqs = [e["seq"] for e in ev]
    assert seqs == sorted(seqs) and len(set(seqs)) == 5
    t = [e["t_s"] for e in ev]
    assert all(b > a for a, b in zip(t, t[1:]))
    e = ev[-1]
    assert set(e) >= {"seq", "t_s", "frame", "fix", "overlay", "stages", "truth"}
    assert e["frame"]["url"] == f"/api/frame?seq={e['seq']}"
    kinds = {it["type"] for it in e["overlay"]["items"]}
    assert {"polyline", "circle", "lattice", "cross"} <= kinds  # the start is the pattern centre


def test_goto_shows_up_in_the_stream(server):
    import httpx

    srv, src = server
    with httpx.Client(base_url=srv.url, timeout=5) as c:
        cx, cy = src.describe()["limits_mm"]["x"][1] / 2, src.describe()["limits_mm"]["y"][1] / 2
        assert c.post("/api/goto", json={"x_mm": cx + 0.5, "y_mm": cy}).status_code == 200
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            st = c.get("/api/state").json()["update"]
            if st and abs(st["truth"]["x_mm"] - (cx + 0.5)) < 1e-9:
                break
            time.sleep(0.05)
        assert abs(st["fix"]["x_mm"] - (cx + 0.5)) < 0.01
        ax = {a["name"]: a for a in st["stages"][0]["axes"]}
        assert ax["x"]["moving"] is False and abs(ax["x"]["position_mm"] - (cx + 0.5)) < 1e-9


@pytest.mark.parametrize(
    "host,loop",
    [
        ("127.0.0.1", True),
        ("localhost", True),
        ("::1", True),
        ("[::1]", True),
        ("127.8.9.10", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.168.1.20", False),
        ("myhost", False),
    ],
)
def test_loopback_detection_and_warning(host, loop):
    assert is_loopback(host) is loop
    w = host_warning(host, allow_control=False, allow_hardware=False)
    assert (w is None) is loop
    if not loop:
        assert host in w and "no encryption" in w
        w2 = host_warning(host, allow_control=True, allow_hardware=True)
        assert "real hardware" in w2 and "pairing secret" in w2


def _closed_by_server(s, bound_s=10.0) -> bool:
    """True once the server closes ``s`` (bounded wait, not a measurement)."""
    s.settimeout(bound_s)
    try:
        while True:
            chunk = s.recv(4096)
            if not chunk:
                return True
    except TimeoutError:
        return False
    except ConnectionResetError:
        return True


def test_idle_and_slow_connections_are_closed_streams_are_not(asset):
    """1100 idle sockets used to starve every request: now each is closed after the header
    timeout (0.3 s here, 10 s by default) while an event stream stays open."""
    src = make_fake(asset, rate_hz=20.0)
    app = create_app(asset, source=src, options=WebOptions())
    with ServerThread(app, header_timeout_s=0.3) as srv:
        idle = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        slow = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        slow.sendall(b"GET / HTTP/1.1\r\nHo")  # slowloris: never finishes its headers
        stream = socket.create_connection(("127.0.0.1", srv.port), timeout=5)
        stream.sendall(f"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n\r\n".encode())
        assert _closed_by_server(idle) and _closed_by_server(slow)
        stream.settimeout(10)
        got = b""
        while got.count(b"event: update") < 3:  # still flowing after the timeout
            chunk = stream.recv(65536)
            assert chunk, "the event stream was closed"
            got += chunk
        for s in (idle, slow, stream):
            s.close()
        assert raw_get(srv.port, "/")[0] == 200
