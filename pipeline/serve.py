"""``pipeline serve DIR``: serve an output folder (a Time Machine, Deep Zoom stills) on localhost.

Python's http.server, with what the viewers need and what a public-facing static server must not
lack (docs/reliability.md, "Server"):

* MIME types of the viewers' files; HTTP Range requests (206 Partial Content): browsers fetch MP4
  videos in byte ranges and cannot seek in a video served without them.
* CORS (on by default, ``--no-cors`` turns it off): every GET/HEAD answer carries
  ``Access-Control-Allow-Origin: *`` and an ``OPTIONS`` preflight is answered, so a viewer on
  another origin (CREATE Lab's, or ours served elsewhere) can load ``tm.json``, ``r.json`` and the
  videos. Only reading methods exist: nothing is written.
* Only files inside the folder: the path is resolved (symlinks included) and must stay under the
  resolved root, so ``ln -s /etc/passwd DIR/leak.txt`` or ``ln -s / DIR/r`` answer 403. No
  directory listings (a folder serves its ``index.html`` or 404).
* Malformed requests get a 4xx and never raise in the handler: a NUL or control character in the
  path, a Range number of any length, unknown methods, over-long lines or headers.
* Bounded resources: at most ``max_connections`` connections are served at once (each its own
  thread; the next ones get an immediate 503), a connection idle for ``timeout`` seconds is
  closed, and a request whose line and headers are not complete ``header_timeout`` seconds after
  its first byte was awaited is closed too (slowloris).
* Binds 127.0.0.1 unless ``--host`` says otherwise; a port in use is one line naming a free one.
"""
from __future__ import annotations

import errno
import http.server
import os
import posixpath
import re
import socket
import sys
import threading
import time
import urllib.parse
from pathlib import Path

from .errors import InputError

MIME = {".mp4": "video/mp4", ".dzi": "application/xml", ".json": "application/json",
        ".js": "text/javascript", ".css": "text/css", ".png": "image/png", ".jpg": "image/jpeg",
        ".html": "text/html", ".svg": "image/svg+xml", ".map": "application/json"}
# One byte range; numbers longer than 18 digits (> 1e18 bytes) are refused before int().
_RANGE = re.compile(r"bytes=(\d{0,18})-(\d{0,18})$", re.ASCII)
_BAD_PATH_CHARS = re.compile(r"[\x00-\x1f\x7f]")
CORS_HEADERS = {"Access-Control-Allow-Origin": "*",
                "Access-Control-Expose-Headers": "Content-Range, Content-Length, Accept-Ranges"}
PREFLIGHT_HEADERS = {"Access-Control-Allow-Methods": "GET, HEAD, OPTIONS",
                     "Access-Control-Allow-Headers": "Range, If-Modified-Since, Cache-Control",
                     "Access-Control-Max-Age": "86400"}
_TIMEOUT = (b"HTTP/1.0 408 Request Timeout\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
_BUSY = (b"HTTP/1.0 503 Service Unavailable\r\nRetry-After: 1\r\nContent-Length: 0\r\n"
         b"Connection: close\r\n\r\n")


class Handler(http.server.SimpleHTTPRequestHandler):
    """Static files under ``root`` with Range support and CORS; quiet unless ``verbose``."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, **MIME}
    server_version = "gaepsi-serve"
    default_request_version = "HTTP/1.0"   # every answer has a status line (never an HTTP/0.9 body)
    sys_version = ""
    verbose = False
    cors = True
    root = "."                     # the resolved folder (set by make_server)

    # ---- the request loop: bounded in time, never raising ------------------------------
    def setup(self):
        self.timeout = self.server.idle_timeout      # socket timeout for every recv/send
        super().setup()

    def handle_one_request(self):
        self._range = None
        self.server.watch(self.connection, self.server.header_timeout)
        try:
            super().handle_one_request()
        except (ConnectionError, TimeoutError, OSError) as err:
            # The peer went away or stalled (or the header deadline shut the socket): nothing to answer.
            self.close_connection = True
            self.server.note("closed", err)
        except Exception as err:                      # a defect in this handler: answer, record, close
            self.close_connection = True
            self.server.note("error", err)
            self._try_send_error(500, "Internal error")
        finally:
            self.server.unwatch(self.connection)

    def parse_request(self):
        self.requestline = str(self.raw_requestline, "iso-8859-1").rstrip("\r\n")
        words = self.requestline.split()
        if len(words) == 2:               # HTTP/0.9 (no version): the base class would await headers
            self.command, self.path, self.request_version = words[0], words[1], "HTTP/1.0"
            self.close_connection = True
            self.send_error(505, "HTTP/0.9 is not supported")
            return False
        ok = super().parse_request()
        if ok:
            self.server.unwatch(self.connection)     # request line and headers are in
        return ok

    def _try_send_error(self, code, message=None):
        try:
            self.send_error(code, message)
        except Exception:  # noqa: BLE001 - the socket may be gone; nothing more to do
            pass

    # ---- methods ----------------------------------------------------------------------
    def do_OPTIONS(self):
        self.send_response(204)
        self.send_header("Allow", "GET, HEAD, OPTIONS")
        if self.cors:
            for key, value in PREFLIGHT_HEADERS.items():
                self.send_header(key, value)
        self.send_header("Content-Length", "0")
        self.end_headers()

    def end_headers(self):
        if self.cors:
            for key, value in CORS_HEADERS.items():
                self.send_header(key, value)
        if self._range is None:
            self.send_header("Accept-Ranges", "bytes")
        self.send_header("Cache-Control", "no-cache")
        super().end_headers()

    def send_error(self, code, message=None, explain=None):
        self._range = getattr(self, "_range", None)
        super().send_error(code, message, explain)

    # ---- paths --------------------------------------------------------------------------
    def resolve(self, url_path: str):
        """(status, file path) for a URL path: 200 and a regular file inside the root, or an
        error status (400 bad path, 403 outside the root, 404 missing or a folder without
        index.html, 301 folder without its trailing slash)."""
        if not url_path.startswith("/"):
            return 400, None
        path = url_path.split("?", 1)[0].split("#", 1)[0]
        path = urllib.parse.unquote(path, errors="strict") if "%" in path else path
        if _BAD_PATH_CHARS.search(path) or len(path) > 4096:
            return 400, None
        parts = [p for p in path.split("/") if p and p != "."]
        if any(p == ".." for p in parts):
            return 403, None
        full = os.path.join(self.root, *parts)
        real = os.path.realpath(full)
        if real != self.root and not real.startswith(self.root + os.sep):
            return 403, None
        if os.path.isdir(real):
            if not path.endswith("/"):
                return 301, None
            real = os.path.join(real, "index.html")
        if not os.path.isfile(real):
            return 404, None
        return 200, real

    def translate_path(self, path):           # only used by the base class's helpers
        status, real = self.resolve(path)
        return real if status == 200 else os.path.join(self.root, "\x00missing")

    def list_directory(self, path):           # never list a folder
        self.send_error(404, "File not found")
        return None

    def send_head(self):
        try:
            status, path = self.resolve(self.path)
        except (ValueError, UnicodeError, OSError):
            status, path = 400, None
        if status == 301:
            path, _, query = self.path.partition("?")
            folder = "/".join(p for p in path.split("/") if p)      # never "//host": no open redirect
            self.send_response(301)
            self.send_header("Location", f"/{folder}/" + (f"?{query}" if query else ""))
            self.send_header("Content-Length", "0")
            self.end_headers()
            return None
        if status != 200:
            self.send_error(status, {400: "Bad request path", 403: "Outside the served folder",
                                     404: "File not found"}[status])
            return None
        try:
            f = open(path, "rb")
        except OSError:
            self.send_error(404, "File not found")
            return None
        try:
            size = os.fstat(f.fileno()).st_size
            header = self.headers.get("Range")
            if header is None:
                self.send_response(200)
                self.send_header("Content-Type", self.guess_type(path))
                self.send_header("Content-Length", str(size))
                self.send_header("Last-Modified", self.date_time_string(int(os.fstat(f.fileno()).st_mtime)))
                self.end_headers()
                return f
            match = _RANGE.match(header.strip())
            if match is None or match.groups() == ("", ""):
                f.close()
                self.send_error(400, "Bad Range header")
                return None
            first, last = match.groups()
            if first == "":                      # suffix range: the last N bytes
                start, end = max(0, size - int(last)), size - 1
            else:
                start, end = int(first), (int(last) if last else size - 1)
            end = min(end, size - 1)
            if start >= size or start > end:
                f.close()
                self._range = True
                self.send_response(416)
                self.send_header("Content-Range", f"bytes */{size}")
                self.send_header("Content-Length", "0")
                self.end_headers()
                return None
            self._range = (start, end - start + 1)
            self.send_response(206)
            self.send_header("Content-Type", self.guess_type(path))
            self.send_header("Accept-Ranges", "bytes")
            self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
            self.send_header("Content-Length", str(end - start + 1))
            self.end_headers()
            f.seek(start)
            return f
        except BaseException:
            f.close()
            raise

    def copyfile(self, source, outputfile):
        if not isinstance(self._range, tuple):
            return super().copyfile(source, outputfile)
        remaining = self._range[1]
        while remaining > 0:
            chunk = source.read(min(65536, remaining))
            if not chunk:
                break
            outputfile.write(chunk)
            remaining -= len(chunk)

    def log_message(self, format, *args):
        if self.verbose:
            super().log_message(format, *args)


class Server(http.server.ThreadingHTTPServer):
    """One thread per connection, at most ``max_connections`` at once; a watchdog closes
    connections whose request has not arrived within ``header_timeout`` seconds."""

    daemon_threads = True
    request_queue_size = 1024     # a burst of connects waits in the kernel, not in SYN retries

    def __init__(self, address, handler, max_connections=64, idle_timeout=15.0, header_timeout=20.0):
        self.max_connections = max_connections
        self.idle_timeout = idle_timeout
        self.header_timeout = header_timeout
        self._slots = threading.BoundedSemaphore(max_connections)
        self._deadlines: dict[socket.socket, float] = {}
        self._lock = threading.Lock()
        self.counts = {"served": 0, "busy": 0, "closed": 0, "timed_out": 0, "error": 0}
        self.errors: list[str] = []                  # defects: exceptions the handler did not foresee
        self._stop = threading.Event()
        super().__init__(address, handler)
        threading.Thread(target=self._watchdog, daemon=True, name="serve-watchdog").start()

    # connection accounting
    def note(self, kind, err=None):
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            if kind == "error":
                self.errors.append(f"{type(err).__name__}: {err}")
                print(f"pipeline serve: internal error: {type(err).__name__}: {err}", file=sys.stderr)

    def watch(self, sock, seconds):
        with self._lock:
            self._deadlines[sock] = time.monotonic() + seconds

    def unwatch(self, sock):
        with self._lock:
            self._deadlines.pop(sock, None)

    def _watchdog(self):
        while not self._stop.wait(0.25):
            now = time.monotonic()
            with self._lock:
                late = [s for s, t in self._deadlines.items() if t < now]
                for s in late:
                    del self._deadlines[s]
                self.counts["timed_out"] += len(late)
            for s in late:                  # part of a request came, not all of it in time
                try:
                    s.setblocking(False)
                    s.send(_TIMEOUT)
                except OSError:
                    pass
                try:
                    s.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

    def active(self) -> int:
        """Connections being served now."""
        return self.max_connections - self._slots._value

    # socketserver hooks
    def process_request(self, request, client_address):
        if not self._slots.acquire(blocking=False):
            self.note("busy")
            try:
                request.setblocking(False)
                request.send(_BUSY)
            except OSError:
                pass
            self.shutdown_request(request)
            return
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._slots.release()
            raise

    def process_request_thread(self, request, client_address):
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.note("served")
            self._slots.release()

    def handle_error(self, request, client_address):
        err = sys.exc_info()[1]
        if isinstance(err, (ConnectionError, TimeoutError)):
            self.note("closed", err)
        else:
            self.note("error", err)

    def server_close(self):
        self._stop.set()
        super().server_close()


def _free_port(host: str) -> int | None:
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, 0))
            return s.getsockname()[1]
    except OSError:
        return None


def make_server(directory, host: str = "127.0.0.1", port: int = 8000, verbose: bool = False,
                cors: bool = True, max_connections: int = 64, idle_timeout: float = 15.0,
                header_timeout: float = 20.0) -> Server:
    """A Server for ``directory`` (port 0 picks a free one: ``server.server_port``)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise InputError("no such folder", where=str(directory))
    if not 0 <= port <= 65535:
        raise InputError("port must be 0..65535", where="--port", value=port)
    if max_connections < 1 or not idle_timeout > 0 or not header_timeout > 0:
        raise InputError("max_connections, idle_timeout and header_timeout must be positive")
    handler = type("H", (Handler,), {"verbose": verbose, "cors": cors,
                                     "root": os.path.realpath(directory)})
    server_cls = Server
    if ":" in host:
        server_cls = type("Server6", (Server,), {"address_family": socket.AF_INET6})
    try:
        return server_cls((host, port), handler, max_connections, idle_timeout, header_timeout)
    except OSError as err:
        if err.errno == errno.EADDRINUSE:
            free = _free_port(host)
            hint = f"; try --port {free}" if free else ""
            raise InputError(f"port {port} is already in use{hint}", where=f"{host}:{port}") from None
        if err.errno == errno.EACCES:
            raise InputError("permission denied (ports below 1024 need root); try --port 8000",
                             where=f"{host}:{port}") from None
        raise InputError(f"cannot listen there: {err.strerror or err}", where=f"{host}:{port}") from None


def serve_in_thread(directory, host: str = "127.0.0.1", port: int = 0, **options) -> Server:
    """Start a server in a daemon thread; returns it (call ``.shutdown()`` when done)."""
    server = make_server(directory, host, port, **options)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server
