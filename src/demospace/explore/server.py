"""The explorer's local web server (stdlib `http.server`, one thread per connection).

Routes: ``GET /`` the page, ``GET /static/<file>`` its scripts and styles (Plotly's
bundled ``plotly.min.js`` from the plotly package; nothing from a CDN),
``GET /api/info``, ``POST /api/decode`` and ``POST /api/export`` (JSON bodies
``{"z": [...]}``). Every request is validated; a bad one gets a 4xx JSON answer
``{"error": "..."}`` and the server carries on. The server binds to 127.0.0.1
unless told otherwise and refuses non-loopback addresses without
``allow_remote=True`` (it has no authentication). Against DNS rebinding (a foreign web
page whose name was re-pointed at 127.0.0.1), every request's Host header, and its Origin
when it sends one, must name a loopback host, the bind address, or (bound to every
interface) an IP address; any other name is refused with 403 (`host_allowed`).
"""

from __future__ import annotations

import ipaddress
import json
import re
import signal
import socket
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from demospace.explore.core import Explorer
from demospace.explore.errors import ExplorerError, RequestError

MAX_BODY = 64 * 1024
STATIC = {"explorer.js": "text/javascript; charset=utf-8", "explorer.css": "text/css; charset=utf-8",
          "plotly.min.js": "text/javascript; charset=utf-8"}
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
       "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'none'")


def _asset(name: str) -> bytes:
    if name == "plotly.min.js":
        try:
            return (resources.files("plotly") / "package_data" / "plotly.min.js").read_bytes()
        except (ModuleNotFoundError, FileNotFoundError):
            raise ExplorerError("the explorer needs the plotly package for its bundled plotly.min.js: "
                                "pip install 'demospace[explore]' (or pip install plotly).") from None
    return (resources.files("demospace.explore") / "static" / name).read_bytes()


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and 'localhost'."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_allowed(netloc: str, bound: str) -> bool:
    """Whether `netloc` (a Host header, or an Origin's host[:port]) names this server bound to
    `bound`: a loopback address or 'localhost', the bind address itself, or any IP address when
    bound to every interface (0.0.0.0, ::). Names other than those are DNS-rebinding material."""
    host = urlsplit(f"//{netloc}").hostname if netloc else None
    if not host:
        return False
    host = host.lower().rstrip(".")
    if is_loopback(host) or host == bound.lower():
        return True
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return bound in ("0.0.0.0", "::", "")


class ExplorerServer(ThreadingHTTPServer):
    """ThreadingHTTPServer holding the `Explorer` and the page's files (read once).

    Request threads are not daemons: `server_close` wakes the idle keep-alive ones and joins them all,
    so an in-flight request finishes (its export is written) and none is left running at interpreter
    exit. CPython 3.11 ends a daemon thread that wants the GIL back during finalisation with
    pthread_exit; when that thread was inside torch's C++ code the forced unwind aborted the whole
    process ("terminate called without an active exception", exit -6)."""

    daemon_threads = False
    request_queue_size = 128
    allow_reuse_address = True

    def __init__(self, explorer: Explorer, host: str, port: int) -> None:
        self.explorer = explorer
        self._connections: set[socket.socket] = set()
        self._connections_lock = threading.Lock()
        self.assets = {"index.html": _asset("index.html"), **{n: _asset(n) for n in STATIC}}
        self.info_body = json.dumps(explorer.info()).encode()
        self.info_revision = explorer.revision
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.address_family = family
        try:
            super().__init__((host, port), ExplorerHandler)
        except OSError as exc:
            raise ExplorerError(f"cannot listen on {host}:{port} ({exc.strerror or exc}); choose another --port "
                                "(0 picks a free one).") from None

    def process_request(self, request: Any, client_address: Any) -> None:
        with self._connections_lock:
            self._connections.add(request)
        super().process_request(request, client_address)

    def shutdown_request(self, request: Any) -> None:
        with self._connections_lock:
            self._connections.discard(request)
        super().shutdown_request(request)

    def server_close(self) -> None:
        """Stop listening, end idle keep-alive connections (their next read sees end-of-file), and
        join every request thread: requests in flight finish and are answered."""
        with self._connections_lock:
            open_connections = list(self._connections)
        for conn in open_connections:
            try:
                conn.shutdown(socket.SHUT_RD)
            except OSError:  # already closed by its handler
                pass
        super().server_close()

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        host = str(host)  # as an f-string shows it
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{port}/"


class ExplorerHandler(BaseHTTPRequestHandler):
    """One connection; JSON in, JSON out; errors are JSON with a 4xx status."""

    server: ExplorerServer
    protocol_version = "HTTP/1.1"
    server_version = "demospace-explorer"
    sys_version = ""
    timeout = 15  # a stalled client loses its connection, not a thread forever
    # one send per response and no Nagle delay: with keep-alive, a header write followed by a
    # separate body write otherwise waits ~40 ms for the client's delayed ACK
    wbufsize = 1 << 16
    disable_nagle_algorithm = True

    # --- plumbing ---------------------------------------------------------------------
    def handle_one_request(self) -> None:
        """As the stdlib's, but an unknown method is a 405 (not 501) and handler bugs a 500."""
        try:
            self.raw_requestline = self.rfile.readline(65537)
            if len(self.raw_requestline) > 65536:
                self.requestline = self.request_version = self.command = ""
                self.send_error(HTTPStatus.REQUEST_URI_TOO_LONG)
                self.wfile.flush()
                return
            if not self.raw_requestline:
                self.close_connection = True
                return
            if not self.parse_request():
                self.wfile.flush()
                return
            method = getattr(self, "do_" + self.command, None) if self.command.isalpha() else None
            if method is None:
                self.send_error(HTTPStatus.METHOD_NOT_ALLOWED, f"method {self.command[:20]!r} not allowed")
                self.wfile.flush()
                return
            try:
                self._check_host()
                method()
            except RequestError as exc:
                self._json(exc.status, {"error": str(exc)}, close=True)
            except (ConnectionError, TimeoutError):
                raise
            except Exception as exc:  # a bug must not take the server down
                self.log_error("internal error: %r", exc)
                self._json(500, {"error": f"internal error: {type(exc).__name__}: {exc}"}, close=True)
            self.wfile.flush()
        except (TimeoutError, ConnectionError):
            self.close_connection = True

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """Errors found while parsing the request (stdlib) as JSON; the client's fault, so 4xx
        (an unsupported HTTP version is answered 400, not 505)."""
        if code >= 500:
            code, message = 400, f"bad request ({message or code})"
        try:
            short = HTTPStatus(code).phrase
        except ValueError:
            short = "Error"
        self.command = getattr(self, "command", "") or ""
        if getattr(self, "request_version", "HTTP/0.9") == "HTTP/0.9":
            self.request_version = "HTTP/1.0"  # always answer with a status line (no HTTP/0.9 replies)
        self._json(code, {"error": message or short}, close=True)

    def _send(self, status: int, body: bytes, ctype: str, close: bool = False,
              extra: dict[str, str] | None = None) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        if close:
            self.send_header("Connection", "close")
            self.close_connection = True
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: Any, close: bool = False) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json", close,
                   {"Cache-Control": "no-store"})

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - stdlib signature
        if getattr(self.server, "verbose", False):
            super().log_message(format, *args)

    def _check_host(self) -> None:
        """403 unless Host (and Origin, when sent) name this server (`host_allowed`)."""
        bound = str(self.server.server_address[0])
        host = self.headers.get("Host") or ""
        if not host_allowed(host, bound):
            raise RequestError(403, f"Host {host[:80]!r} is not this explorer's address; open it as "
                                    "http://127.0.0.1:<port>/ (other host names are refused).")
        origin = self.headers.get("Origin")
        if origin and origin != "null" and not host_allowed(urlsplit(origin).netloc, bound):
            raise RequestError(403, "cross-origin requests are refused.")

    # --- routes -------------------------------------------------------------------------
    def _path(self) -> str:
        path = urlsplit(self.path).path
        if not path.startswith("/") or len(path) > 200:
            raise RequestError(400, "bad request path.")
        return path

    def do_GET(self) -> None:  # noqa: N802 - stdlib naming
        path = self._path()
        if path in ("/", "/index.html"):
            self._send(200, self.server.assets["index.html"], "text/html; charset=utf-8",
                       extra={"Content-Security-Policy": CSP, "Cache-Control": "no-store"})
        elif path.startswith("/static/") and path[len("/static/"):] in STATIC:
            name = path[len("/static/"):]
            self._send(200, self.server.assets[name], STATIC[name], extra={"Cache-Control": "max-age=3600"})
        elif path == "/api/info":
            ex = self.server.explorer
            ex.refresh()
            if ex.revision != self.server.info_revision:  # the entry was validated again: the page gets its new box
                self.server.info_body, self.server.info_revision = json.dumps(ex.info()).encode(), ex.revision
            self._send(200, self.server.info_body, "application/json", extra={"Cache-Control": "no-store"})
        elif path == "/favicon.ico":
            self._send(204, b"", "image/x-icon")
        else:
            raise RequestError(404, f"no such page {path[:80]!r}; the explorer serves / and /api/*.")

    do_HEAD = do_GET  # noqa: N815

    def do_POST(self) -> None:  # noqa: N802
        path = self._path()
        if path not in ("/api/decode", "/api/export"):
            raise RequestError(404, f"no such endpoint {path[:80]!r}.")
        payload = self._body()
        ex = self.server.explorer
        z = ex.parse_z(payload)
        if path == "/api/decode":
            self._json(200, ex.decode(z))
        else:
            self._json(200, ex.export(z, payload.get("formats", ["csv", "json"])))

    def _method_not_allowed(self) -> None:
        raise RequestError(405, f"method {self.command} not allowed; use GET or POST.")

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _method_not_allowed  # noqa: N815

    def _body(self) -> Any:
        ctype = (self.headers.get("Content-Type") or "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise RequestError(415, "POST bodies must be JSON (Content-Type: application/json).")
        origin = self.headers.get("Origin")
        if origin and origin != "null" and urlsplit(origin).netloc != self.headers.get("Host"):
            raise RequestError(403, "cross-origin requests are refused.")
        if self.headers.get("Transfer-Encoding"):
            raise RequestError(411, "send a Content-Length (chunked bodies are not accepted).")
        length = self.headers.get("Content-Length")
        if length is None or not re.fullmatch(r"[0-9]{1,12}", length.strip()):  # ASCII digits only
            raise RequestError(411, "a Content-Length header (a number of bytes) is required.")
        n = int(length)
        if n > MAX_BODY:
            raise RequestError(413, f"body of {n} bytes is too large (at most {MAX_BODY}).")
        raw = self.rfile.read(n)
        if len(raw) != n:  # end of file inside the body: the client hung up, or the server is closing
            raise ConnectionError("the connection ended inside the request body")  # no one to answer

        def no_constants(name: str) -> None:
            raise RequestError(400, f"{name} is not allowed in requests.")

        def bounded_int(text: str) -> int:
            if len(text.lstrip("-")) > 300:  # beyond a float's range; int() refuses 4,300 digits
                raise RequestError(400, "a number in the request is too large.")
            return int(text)

        try:
            return json.loads(raw.decode("utf-8"), parse_constant=no_constants, parse_int=bounded_int)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError, ValueError) as exc:
            raise RequestError(400, f"body is not valid JSON ({type(exc).__name__}).") from None


def make_server(explorer: Explorer, host: str = "127.0.0.1", port: int = 0,
                allow_remote: bool = False) -> ExplorerServer:
    """An `ExplorerServer` bound to host:port (port 0: any free port), not yet serving.

    Refuses a non-loopback `host` unless `allow_remote` (the explorer has no login:
    anyone who can reach the port can decode and export)."""
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ExplorerError(f"port {port!r}: use 0-65535 (0 picks a free port).")
    if not is_loopback(host) and not allow_remote:
        raise ExplorerError(f"refusing to listen on {host!r}: it is not a loopback address, and the explorer has "
                            "no authentication. Use 127.0.0.1 (default), or pass --allow-remote if every machine "
                            "that can reach this address may use it.")
    return ExplorerServer(explorer, host, port)


def start_in_thread(server: ExplorerServer) -> threading.Thread:
    """Serve in a daemon thread (tests, notebooks); stop with ``server.shutdown()``, then
    ``server.server_close()`` to join the request threads."""
    th = _accept_thread(server)
    th.start()
    return th


def _accept_thread(server: ExplorerServer) -> threading.Thread:
    return threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True,
                            name="demospace-explorer")


def serve(source: str | Path, host: str = "127.0.0.1", port: int = 8765, allow_remote: bool = False,
          library: str | Path | None = None, export_dir: str | Path = "exports",
          duration: float | None = None, on_ready: Any = None, device: str = "cpu") -> None:
    """Open `source` (model folder or library entry) and serve the explorer until Ctrl-C."""
    explorer = Explorer(source, library, export_dir=export_dir, duration=duration, device=device)
    server = make_server(explorer, host, port, allow_remote)
    if threading.current_thread() is threading.main_thread():
        # a process started in the background by a non-interactive shell inherits SIGINT as
        # ignored, and Ctrl-C (or a supervisor's SIGINT) would then never stop the server
        signal.signal(signal.SIGINT, signal.default_int_handler)
    # the accept loop runs in a thread of its own, so Ctrl-C lands in this wait and never inside
    # ThreadingMixIn.process_request (between registering a request thread and starting it)
    loop = _accept_thread(server)
    started = False
    try:  # from the first line printed on: a Ctrl-C at any point stops the server cleanly
        if on_ready is not None:
            on_ready(server)
        loop.start()
        started = True
        while loop.is_alive():
            loop.join(0.25)
    except KeyboardInterrupt:
        pass
    finally:
        # a Ctrl-C inside Thread.start() can land after the loop began (it may even have served a
        # request): stop it then too; shutdown() before serve_forever runs makes it return at once
        if started or loop.is_alive():
            server.shutdown()
        server.server_close()
