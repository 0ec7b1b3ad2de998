"""The ASGI application: the pattern page, the monitor page and their small JSON API.

Routes (nothing else is served; every byte comes from memory, never from a path built
out of a request):

========================  ==============================================================
``GET /``, ``/display``   the pattern page (static/display.html)
``GET /monitor``          the monitor page (static/monitor.html)
``GET /static/NAME``      a file of the package's static/ folder, by exact name
``GET /pattern.png``      the chosen pattern, byte for byte; ``/pattern.json`` likewise
``GET /api/config``       pattern size, monitor source, whether control is on
``GET /api/state``        the latest update and the trace so far
``GET /api/events``       server-sent events: one ``update`` per locator step
``GET /api/frame``        the latest camera frame (JPEG or PNG)
``POST /api/goto``        {"x_mm", "y_mm"}: only with allow_control; 403 for real hardware
``POST /api/halt``        stop motion: same rules                    unless allow_hardware
========================  ==============================================================
"""

from __future__ import annotations

import hmac
import json
import math
from contextlib import asynccontextmanager
from dataclasses import dataclass
from importlib import resources
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import JSONResponse, PlainTextResponse, Response, StreamingResponse
from starlette.routing import Route

from ..errors import ConfigError, SpiralposError
from ..jsonfile import loads_bounded
from .pattern_asset import PatternAsset
from .source import Hub, MonitorSource, MoveBusyError, json_safe

__all__ = ["WebOptions", "create_app", "LOOPBACK_HOSTS", "STATIC_TYPES", "MAX_BODY_BYTES"]

#: the largest request body the control endpoints read (a goto is ~60 bytes)
MAX_BODY_BYTES = 4096

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")

STATIC_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".webmanifest": "application/manifest+json",
    ".png": "image/png",
    ".svg": "image/svg+xml",
}

# Only our own scripts, styles and images; frames arrive as blobs.  No inline script at all.
CSP = (
    "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
    "connect-src 'self'; manifest-src 'self'; base-uri 'none'; form-action 'self'; "
    "frame-ancestors 'none'"
)


@dataclass(frozen=True)
class WebOptions:
    """What the server allows.

    Parameters
    ----------
    allow_control : bool
        Create the control endpoints (goto, halt).  Without it they do not exist (404).
    allow_hardware : bool
        Let them move a stage that is not simulated.  Without it they answer 403 there.
    allowed_hosts : tuple of str
        Host names the server answers to (``Host`` header; a guard against DNS
        rebinding).  No wildcard: :func:`spiralpos.web.server.allowed_hosts` lists the
        machine's own names and addresses for a LAN bind.
    pairing_secret : str, optional
        With it, goto and halt need the header ``X-Spiralpos-Pair: SECRET`` (the monitor
        page takes it from the ``#pair=SECRET`` of the link the server prints): a page
        on another site, or a device that only reaches the port, can not move the stage.
    """

    allow_control: bool = False
    allow_hardware: bool = False
    allowed_hosts: tuple[str, ...] = LOOPBACK_HOSTS
    pairing_secret: str | None = None

    def __post_init__(self):
        if any("*" in h for h in self.allowed_hosts):
            raise ConfigError(
                "allowed_hosts", self.allowed_hosts, "host names or addresses (no wildcard: the Host check stays on)"
            )
        if self.pairing_secret is not None and (
            not isinstance(self.pairing_secret, str) or len(self.pairing_secret) < 16
        ):
            raise ConfigError("pairing_secret", "...", "a string of 16 characters or more")


def _static_files() -> dict[str, tuple[bytes, str]]:
    """Name -> (bytes, content type) of the package's static assets, read once."""
    out = {}
    for entry in resources.files("spiralpos.web").joinpath("static").iterdir():
        name = entry.name
        ext = name[name.rfind(".") :] if "." in name else ""
        if entry.is_file() and ext in STATIC_TYPES and not name.startswith("."):
            out[name] = (entry.read_bytes(), STATIC_TYPES[ext])
    return out


class _SecurityHeaders:
    """Pure ASGI middleware: the same protective headers on every response."""

    HEADERS = (
        (b"content-security-policy", CSP.encode()),
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"cross-origin-opener-policy", b"same-origin"),
        (b"cross-origin-resource-policy", b"same-origin"),
        (b"x-frame-options", b"DENY"),
    )

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = dict(message)
                message["headers"] = [*message.get("headers", []), *self.HEADERS]
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _json(obj, status_code: int = 200) -> JSONResponse:
    return JSONResponse(json_safe(obj), status_code=status_code, headers={"cache-control": "no-store"})


def _error(status_code: int, message: str) -> JSONResponse:
    return _json({"error": message}, status_code)


def create_app(
    asset: PatternAsset, *, source: MonitorSource | None = None, options: WebOptions = WebOptions()
) -> Starlette:
    """The ASGI app serving ``asset`` on the pattern page and ``source`` on the monitor.

    Parameters
    ----------
    asset : PatternAsset
        The pattern to show.
    source : MonitorSource or None
        The live system; None serves the pattern page only (the monitor says so).
    options : WebOptions
        What the pages may do (control, hardware) and which hosts they answer to.

    Returns
    -------
    Starlette
        The app.
    """
    static = _static_files()
    hub = Hub(source) if source is not None else None
    control_routes = options.allow_control and source is not None

    def page(name: str):
        body, ctype = static[name]

        async def endpoint(request: Request) -> Response:
            return Response(body, media_type=ctype, headers={"cache-control": "no-cache"})

        return endpoint

    async def static_file(request: Request) -> Response:
        # An exact key lookup: "..", encoded slashes or absolute paths can only miss.
        hit = static.get(request.path_params["name"])
        if hit is None:
            return PlainTextResponse("not found", status_code=404)
        return Response(hit[0], media_type=hit[1], headers={"cache-control": "no-cache"})

    async def pattern_png(request: Request) -> Response:
        return Response(
            asset.png,
            media_type="image/png",
            headers={"cache-control": "no-store", "x-pattern-sha256": asset.png_sha256},
        )

    async def pattern_json(request: Request) -> Response:
        return Response(asset.json, media_type="application/json", headers={"cache-control": "no-store"})

    def control_state() -> tuple[bool, str]:
        if source is None:
            return False, "no live source"
        if not options.allow_control:
            return False, "start the server with --allow-control to move the stage from here"
        if not source.simulated_stage and not options.allow_hardware:
            return False, "the stage is real hardware: --allow-hardware is needed as well"
        return True, ""

    async def config(request: Request) -> Response:
        ok, why = control_state()
        return _json(
            {
                "pattern": {
                    "width_px": asset.width_px,
                    "height_px": asset.height_px,
                    "origin": asset.origin,
                    "png_sha256": asset.png_sha256,
                },
                "monitor": source.describe() if source is not None else None,
                "control": {"enabled": ok, "reason": why, "pairing": options.pairing_secret is not None},
            }
        )

    def need_hub() -> Response | None:
        if hub is None:
            return _error(404, "this server has no live source (spiralpos display --monitor none)")
        hub.ensure_started()
        return None

    async def state(request: Request) -> Response:
        if (r := need_hub()) is not None:
            return r
        u = hub.latest
        return _json({"update": u.to_dict() if u is not None else None, "trace": hub.trace(), "error": hub.error})

    async def frame(request: Request) -> Response:
        if (r := need_hub()) is not None:
            return r
        u = hub.latest
        if u is None or u.frame is None:
            return _error(404, "no frame yet")
        return Response(
            u.frame, media_type=u.frame_mime, headers={"cache-control": "no-store", "x-frame-seq": str(u.seq)}
        )

    async def events(request: Request) -> Response:
        if (r := need_hub()) is not None:
            return r

        async def stream():
            yield "retry: 1000\n\n"
            async for u in hub.updates():
                if u is None:
                    yield ": keep-alive\n\n"
                elif isinstance(u, str):
                    yield f"event: failure\ndata: {json.dumps({'error': u})}\n\n"
                else:
                    data = json.dumps(json_safe(u.to_dict()), separators=(",", ":"), allow_nan=False)
                    yield f"id: {u.seq}\nevent: update\ndata: {data}\n\n"

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"cache-control": "no-store", "x-accel-buffering": "no"}
        )

    async def read_json_body(request: Request):
        """The request's JSON object, or a 4xx: at most MAX_BODY bytes, nesting capped."""
        chunks, size = [], 0
        async for chunk in request.stream():
            size += len(chunk)
            if size > MAX_BODY_BYTES:
                return _error(413, f"request body over {MAX_BODY_BYTES} bytes")
            chunks.append(chunk)
        raw = b"".join(chunks)
        try:
            body = loads_bounded(raw.decode("utf-8") if raw else "{}")
        except (UnicodeDecodeError, ValueError) as exc:
            return _error(422, f"not JSON: {str(exc)[:200]}")
        if not isinstance(body, dict):
            return _error(422, "send a JSON object")
        return body

    def check_control_request(request: Request) -> Response | None:
        """403 for hardware without allow_hardware; refuse cross-site and non-JSON posts."""
        ok, why = control_state()
        if not ok:
            return _error(403, why)
        origin = request.headers.get("origin")
        if origin is not None and urlsplit(origin).netloc != request.headers.get("host"):
            return _error(403, "cross-origin request refused")
        if options.pairing_secret is not None:
            given = request.headers.get("x-spiralpos-pair", "")
            if not hmac.compare_digest(given.encode("utf-8", "replace"), options.pairing_secret.encode()):
                return _error(
                    403, "not paired: open the monitor link the server printed (it carries the pairing secret)"
                )
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return _error(415, "send JSON (content-type: application/json)")
        return None

    async def goto(request: Request) -> Response:
        if (r := check_control_request(request)) is not None:
            return r
        body = await read_json_body(request)
        if isinstance(body, Response):
            return body
        try:
            x, y = body["x_mm"], body["y_mm"]
            if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in (x, y)):
                raise TypeError
            x, y = float(x), float(y)
            replace = body.get("replace", False)
            if not isinstance(replace, bool):
                raise TypeError
        except (ValueError, KeyError, TypeError, AttributeError, OverflowError):
            return _error(422, 'expected {"x_mm": number, "y_mm": number, "replace": optional bool}')
        if not (math.isfinite(x) and math.isfinite(y)):
            return _error(422, "x_mm and y_mm must be finite")
        try:
            answer = await run_in_threadpool(lambda: source.goto(x, y, replace=replace))
        except MoveBusyError as exc:
            return _error(409, str(exc))
        except SpiralposError as exc:
            return _error(422, str(exc))
        answer = answer if isinstance(answer, dict) else {}
        return _json({"ok": True, "target_mm": [x, y], "superseded": answer.get("superseded")})

    async def halt(request: Request) -> Response:
        if (r := check_control_request(request)) is not None:
            return r
        try:
            answer = await run_in_threadpool(source.halt)
        except SpiralposError as exc:
            # the stop itself reported a fault (a GRBL alarm): said, not a bare 500
            return _error(503, f"halt: the stage reported: {exc}")
        answer = answer if isinstance(answer, dict) else {}
        return _json({"ok": True, "halted": answer.get("halted", [])})

    async def favicon(request: Request) -> Response:
        return Response(status_code=204)  # no icon: but no 404 in every browser console

    routes = [
        Route("/", page("display.html")),
        Route("/favicon.ico", favicon),
        Route("/display", page("display.html")),
        Route("/monitor", page("monitor.html")),
        Route("/static/{name}", static_file),
        Route("/pattern.png", pattern_png),
        Route("/pattern.json", pattern_json),
        Route("/api/config", config),
        Route("/api/state", state),
        Route("/api/events", events),
        Route("/api/frame", frame),
    ]
    if control_routes:
        routes += [Route("/api/goto", goto, methods=["POST"]), Route("/api/halt", halt, methods=["POST"])]

    @asynccontextmanager
    async def lifespan(app):
        yield
        if hub is not None:
            await run_in_threadpool(hub.stop)

    app = Starlette(
        routes=routes,
        lifespan=lifespan,
        middleware=[
            Middleware(_SecurityHeaders),
            Middleware(TrustedHostMiddleware, allowed_hosts=list(options.allowed_hosts), www_redirect=False),
        ],
    )
    app.state.hub = hub
    app.state.asset = asset
    return app
