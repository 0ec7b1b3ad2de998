"""Running the app with uvicorn: in the foreground (the CLI) or in a thread (tests, docs)."""

from __future__ import annotations

import ipaddress
import socket
import threading

__all__ = ["is_loopback", "host_warning", "open_socket", "ServerThread", "serve"]


def is_loopback(host: str) -> bool:
    """True for names and addresses that only this machine can reach."""
    h = host.strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False   # a name: it may resolve to anything


def host_warning(host: str, *, allow_control: bool, allow_hardware: bool) -> str | None:
    """The warning printed for a non-loopback bind address, or None for a loopback one."""
    if is_loopback(host):
        return None
    msg = (f"warning: serving on {host}: any device that can reach this machine can open these "
           "pages; there is no password and no encryption.")
    if allow_control:
        msg += (" --allow-control is on: anyone who can reach it can also move the "
                + ("stage, including real hardware (--allow-hardware)." if allow_hardware
                   else "simulated stage."))
    return msg


def open_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket (port 0: a free one, read it back with getsockname)."""
    info = socket.getaddrinfo(host.strip("[]"), port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(info[0], socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(info[4])
    sock.listen(64)
    sock.set_inheritable(True)
    return sock


def _config(app, sock_host: str, port: int, log_level: str):
    import uvicorn

    # A short graceful shutdown: event streams never end by themselves.
    return uvicorn.Config(app, host=sock_host, port=port, log_level=log_level, access_log=False,
                          timeout_graceful_shutdown=1, ws="none", lifespan="on")


def _server(app, host: str, port: int, log_level: str):
    """A uvicorn server that ends the app's event streams before it waits for them."""
    import uvicorn

    class Server(uvicorn.Server):
        async def shutdown(self, sockets=None):
            hub = getattr(getattr(app, "state", None), "hub", None)
            if hub is not None:
                hub.close_streams()
            await super().shutdown(sockets)

    return Server(_config(app, host, port, log_level))


def serve(app, host: str, port: int, *, log_level: str = "warning") -> None:
    """Serve ``app`` until interrupted (Ctrl-C)."""
    sock = open_socket(host, port)
    _server(app, host, port, log_level).run(sockets=[sock])


class ServerThread:
    """The app on a free loopback port in a background thread; a context manager.

    >>> with ServerThread(app) as srv:      # doctest: +SKIP
    ...     print(srv.url)
    """

    def __init__(self, app, *, host: str = "127.0.0.1", port: int = 0, log_level: str = "warning"):
        self._sock = open_socket(host, port)
        self.port = self._sock.getsockname()[1]
        self.url = f"http://{host}:{self.port}"
        self._server = _server(app, host, self.port, log_level)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self._sock]},
                                        name="spiralpos-web", daemon=True)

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
