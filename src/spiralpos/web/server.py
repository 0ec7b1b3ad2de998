"""Running the app with uvicorn: in the foreground (the CLI) or in a thread (tests, docs)."""

from __future__ import annotations

import ipaddress
import secrets
import socket
import threading

from ..errors import ConfigError, SpiralposError

__all__ = [
    "is_loopback",
    "host_warning",
    "open_socket",
    "ServerThread",
    "serve",
    "allowed_hosts",
    "new_pairing_secret",
    "HEADER_TIMEOUT_S",
    "MAX_CONNECTIONS",
]

#: a connection that has not sent a whole request (headers) within this is closed, s
HEADER_TIMEOUT_S = 10.0
#: open connections (and event streams) at most; beyond, 503 and closed at once
MAX_CONNECTIONS = 400


class ServeError(SpiralposError, OSError):
    """The server can not listen where it was asked to (address in use, unknown host)."""


def new_pairing_secret() -> str:
    """A fresh secret for the pairing link (128 bits, URL-safe).

    Returns
    -------
    str
        The secret, 22 URL-safe base64 characters.
    """
    return secrets.token_urlsafe(16)


def _own_addresses() -> set[str]:
    """This machine's names and addresses, as far as the standard library can tell."""
    out = {"localhost", "127.0.0.1", "::1"}
    names = {socket.gethostname(), socket.getfqdn()}
    for n in list(names):
        if n:
            out.add(n.lower())
            try:
                for info in socket.getaddrinfo(n, None):
                    out.add(info[4][0])
            except OSError:
                pass
    for fam, probe in ((socket.AF_INET, "192.0.2.1"), (socket.AF_INET6, "2001:db8::1")):
        try:  # the address outgoing traffic would use (no packet is sent)
            with socket.socket(fam, socket.SOCK_DGRAM) as s_:
                s_.connect((probe, 9))
                out.add(s_.getsockname()[0])
        except OSError:
            pass
    return out


def allowed_hosts(bind_host: str, extra=()) -> tuple[str, ...]:
    """Host header values the server answers to: never ``*``.

    A loopback bind: the loopback names and the bind address itself.  Any other bind:
    also this machine's own names and addresses (for 0.0.0.0 / :: every one we find), and
    ``extra`` (``--allowed-host``).  Anything else - a rebinding domain, a forged Host -
    gets 400.

    Parameters
    ----------
    bind_host : str
        The address the server binds to (``--host``).
    extra : iterable of str
        More host names or addresses (``--allowed-host``), no wildcards.

    Returns
    -------
    tuple of str
        The allowed Host values, lower case, IPv6 addresses in brackets, sorted.

    Raises
    ------
    ConfigError
        An ``extra`` entry that is empty or has a wildcard.
    """
    h = bind_host.strip("[]").lower()
    out = {"localhost", "127.0.0.1", "[::1]", h if ":" not in h else f"[{h}]"}
    if not is_loopback(bind_host):
        for a in _own_addresses():
            out.add(f"[{a}]" if ":" in a else a)
    out.discard("0.0.0.0")
    out.discard("[::]")
    for e in extra:
        e = str(e).strip().lower()
        if not e or e == "*" or "*" in e:
            raise ConfigError("--allowed-host", e, "a host name or address (no wildcards)")
        out.add(e)
    return tuple(sorted(out))


def is_loopback(host: str) -> bool:
    """True for names and addresses that only this machine can reach.

    Parameters
    ----------
    host : str
        A host name or address (IPv6 in brackets or not).

    Returns
    -------
    bool
        ``localhost`` or a loopback address (any other name: False).
    """
    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False  # a name: it may resolve to anything


def host_warning(host: str, *, allow_control: bool, allow_hardware: bool) -> str | None:
    """The warning printed for a non-loopback bind address, or None for a loopback one.

    Parameters
    ----------
    host : str
        The bind address.
    allow_control : bool
        The pages may move the stage (``--allow-control``).
    allow_hardware : bool
        The pages may move a real stage too (``--allow-hardware``).

    Returns
    -------
    str or None
        The warning.
    """
    if is_loopback(host):
        return None
    msg = f"warning: serving on {host}: any device that can reach this machine can open these pages (no encryption)."
    if allow_control:
        msg += (
            " --allow-control is on: moving the "
            + ("stage, including real hardware (--allow-hardware)," if allow_hardware else "simulated stage")
            + " needs the pairing secret in the monitor link printed below; share it only "
            "with the devices that should control the stage."
        )
    return msg


def open_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket (port 0: a free one, read it back with getsockname).

    Parameters
    ----------
    host : str
        The address or name to bind to.
    port : int
        The TCP port (0: a free one).

    Returns
    -------
    socket.socket
        The listening socket, inheritable.

    Raises
    ------
    ServeError
        One line, for a host that does not resolve or an address in use.
    """
    try:
        info = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)[0]
    except (OSError, UnicodeError) as exc:
        raise ServeError(f"can not resolve --host {host!r}: {getattr(exc, 'strerror', None) or exc}") from None
    sock = socket.socket(info[0], socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(info[4])
        sock.listen(64)
    except OSError as exc:
        sock.close()
        raise ServeError(f"can not listen on {host} port {port}: {exc.strerror or exc}") from None
    sock.set_inheritable(True)
    return sock


def _protocol(header_timeout_s: float = HEADER_TIMEOUT_S):
    """uvicorn's h11 protocol, with a bound on the time to a whole request: idle and
    slow (slowloris) connections are closed after HEADER_TIMEOUT_S, streams are not."""
    from uvicorn.protocols.http.h11_impl import H11Protocol

    class TimedH11(H11Protocol):
        def connection_made(self, transport):
            super().connection_made(transport)
            self._arm()

        def _arm(self):
            self._armed_cycle = self.cycle
            self._header_timer = self.loop.call_later(header_timeout_s, self._too_slow)

        def _too_slow(self):
            idle = self.cycle is self._armed_cycle and (self.cycle is None or self.cycle.response_complete)
            if idle and not self.transport.is_closing():
                self.transport.close()

        def on_response_complete(self):
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()

        def connection_lost(self, exc):
            t = getattr(self, "_header_timer", None)
            if t is not None:
                t.cancel()
            super().connection_lost(exc)

    return TimedH11


def _config(app, sock_host: str, port: int, log_level: str, header_timeout_s: float = HEADER_TIMEOUT_S):
    import uvicorn

    # A short graceful shutdown: event streams never end by themselves.
    return uvicorn.Config(
        app,
        host=sock_host,
        port=port,
        log_level=log_level,
        access_log=False,
        timeout_graceful_shutdown=1,
        ws="none",
        lifespan="on",
        http=_protocol(header_timeout_s),
        limit_concurrency=MAX_CONNECTIONS,
        timeout_keep_alive=5,
        h11_max_incomplete_event_size=64 * 1024,
    )


def _server(app, host: str, port: int, log_level: str, header_timeout_s: float = HEADER_TIMEOUT_S):
    """A uvicorn server that ends the app's event streams before it waits for them."""
    import uvicorn

    class Server(uvicorn.Server):
        async def shutdown(self, sockets=None):
            hub = getattr(getattr(app, "state", None), "hub", None)
            if hub is not None:
                hub.close_streams()
            await super().shutdown(sockets)

    return Server(_config(app, host, port, log_level, header_timeout_s))


def serve(app, host: str, port: int, *, log_level: str = "warning") -> None:
    """Serve ``app`` until interrupted (Ctrl-C).

    Parameters
    ----------
    app : Starlette
        The ASGI app (:func:`~spiralpos.web.app.create_app`).
    host : str
        The address or name to bind to.
    port : int
        The TCP port (0: a free one).
    log_level : str
        The log level of uvicorn.

    Raises
    ------
    ServeError
        The socket can not be opened (:func:`open_socket`).
    """
    serve_socket(app, open_socket(host, port), host, log_level=log_level)


def serve_socket(app, sock: socket.socket, host: str, *, log_level: str = "warning") -> None:
    """Serve ``app`` on a socket from :func:`open_socket` until interrupted."""
    try:
        _server(app, host, sock.getsockname()[1], log_level).run(sockets=[sock])
    finally:
        sock.close()


class ServerThread:
    """The app on a free loopback port in a background thread; a context manager.

    >>> with ServerThread(app) as srv:  # doctest: +SKIP
    ...     print(srv.url)
    """

    def __init__(
        self,
        app,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        log_level: str = "warning",
        header_timeout_s: float = HEADER_TIMEOUT_S,
    ):
        self._sock = open_socket(host, port)
        self.port = self._sock.getsockname()[1]
        self.url = f"http://{host}:{self.port}"
        self._server = _server(app, host, self.port, log_level, header_timeout_s)
        self._thread = threading.Thread(
            target=self._server.run, kwargs={"sockets": [self._sock]}, name="spiralpos-web", daemon=True
        )

    def start(self, timeout_s: float = 10.0) -> ServerThread:
        import time

        self._thread.start()
        deadline = time.monotonic() + timeout_s
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the web server did not start")
            time.sleep(0.01)
        return self

    def stop(self, timeout_s: float = 10.0) -> None:
        self._server.should_exit = True
        self._thread.join(timeout_s)
        self._sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
