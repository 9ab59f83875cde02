"""Seeded fuzz of `pipeline serve` (issue 16, docs/reliability.md "Server").

About 60 kinds of request — odd methods, paths (traversal, symlinks out, NUL, bad UTF-8, over-long),
versions, headers (Range forms, too many, over-long, folded), transports (slowloris, idle, half
requests, binary garbage, a TLS hello) — each tried with seeded variations over raw sockets. Every
answer must start with a valid status line (or, for a request that never completes, be a 408 or a
close), never a byte from outside the served folder, and the server must record no exception in
its handler and keep answering a plain GET.
"""
from __future__ import annotations

import random
import re
import socket
import threading
import time
from collections import Counter

import pytest

from conftest import fuzz_tries
from pipeline.serve import serve_in_thread

pytestmark = pytest.mark.fuzz

SECRET = b"SECRET-OUTSIDE-THE-ROOT"
STATUS = re.compile(rb"^HTTP/1\.[01] (\d{3}) ")
VALID = {200, 204, 206, 301, 400, 403, 404, 408, 414, 416, 431, 501, 503, 505}
IDLE, HEADER = 0.4, 0.6          # the fuzzed server's idle and header timeouts (s)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzzserve")
    root = base / "out"
    (root / "ds" / "0" / "0").mkdir(parents=True)
    (root / "ds" / "0" / "0" / "0.mp4").write_bytes(bytes(range(256)) * 64)
    (root / "tm.json").write_text('{"datasets": []}')
    (root / "index.html").write_text("<html></html>")
    (root / "empty.json").write_bytes(b"")
    (root / "sub").mkdir()
    (base / "secret.txt").write_bytes(SECRET)
    (root / "leak.txt").symlink_to(base / "secret.txt")
    (root / "up").symlink_to(base)
    (root / "loop").symlink_to(root / "loop")
    srv = serve_in_thread(root, max_connections=16, idle_timeout=IDLE, header_timeout=HEADER)
    yield srv
    srv.shutdown()
    srv.server_close()


PATHS = ["/tm.json", "/", "/index.html", "/ds/0/0/0.mp4", "/empty.json", "/sub", "/sub/", "/nope",
         "/leak.txt", "/up/secret.txt", "/up/", "/loop", "/loop/x", "/../secret.txt",
         "/%2e%2e/secret.txt", "/%2E%2E%2Fsecret.txt", "/%252e%252e/secret.txt", "/..\\secret.txt",
         "/sub/../../secret.txt", "/./././tm.json", "//tm.json", "///up//secret.txt",
         "/tm.json%00", "/tm\x00.json", "/%ff%fe%fd", "/%c0%ae%c0%ae/secret.txt", "/\x01\x7f",
         "/" + "a" * 5000, "/" + "a/" * 3000, "http://127.0.0.1/tm.json", "*", "", "tm.json",
         "/tm.json?x=/../../secret.txt", "/tm.json#frag", "/ünïcödé", "/%e2%82%ac", "/tm.json;p=1",
         "/%", "/%zz", "/sub%2f..%2f..%2fsecret.txt"]
RANGES = ["bytes=0-0", "bytes=0-", "bytes=-1", "bytes=-0", "bytes=100-50", "bytes=16383-",
          "bytes=16384-", "bytes=" + "9" * 4300 + "-", "bytes=-" + "1" * 4300, "bytes=0-" + "7" * 25,
          "bytes=-", "bytes=", "bytes=0-1,2-3", "items=0-1", "bytes=a-b", " bytes = 0 - 1 ",
          "bytes=-5-", "bytes=\u00b2-\u00b3", "bytes=0x10-", "bytes=+1-2"]
METHODS = ["GET", "HEAD", "OPTIONS", "POST", "PUT", "DELETE", "PATCH", "TRACE", "CONNECT", "BREW",
           "get", "G\x00ET", "M" * 1000, "GET\tGET"]


def _req(method="GET", path="/tm.json", version="HTTP/1.0", headers=()):
    lines = [f"{method} {path} {version}"] + [f"{k}: {v}" for k, v in headers]
    return ("\r\n".join(lines) + "\r\n\r\n").encode("utf-8", "surrogateescape")


def kinds(rng: random.Random):
    """name -> a function giving (bytes to send, how to send them)."""
    path = lambda: rng.choice(PATHS)                                         # noqa: E731
    k = {}
    for m in METHODS:
        k[f"method {m[:8]!r}"] = lambda m=m: (_req(m, path()), "send")
    k["path"] = lambda: (_req("GET", path()), "send")
    k["path HEAD"] = lambda: (_req("HEAD", path()), "send")
    k["path 70000"] = lambda: (_req("GET", "/" + "b" * 70000), "send")
    k["range"] = lambda: (_req("GET", path(), headers=[("Range", rng.choice(RANGES))]), "send")
    k["range video"] = lambda: (_req("GET", "/ds/0/0/0.mp4", headers=[("Range", rng.choice(RANGES))]), "send")
    k["range twice"] = lambda: (_req(headers=[("Range", rng.choice(RANGES)), ("Range", rng.choice(RANGES))]), "send")
    k["range HEAD"] = lambda: (_req("HEAD", headers=[("Range", rng.choice(RANGES))]), "send")
    k["version 0.9"] = lambda: (f"GET {path()}\r\n".encode("utf-8", "surrogateescape"), "send")
    for v in ["HTTP/1.1", "HTTP/2.0", "HTTP/1.x", "HTTP/1.0.0", "FTP/1.0", "HTTP/", "http/1.0", "HTTP/99999999999999999999.0"]:
        k[f"version {v[:12]}"] = lambda v=v: (_req("GET", path(), v), "send")
    k["101 headers"] = lambda: (_req(headers=[(f"X-{i}", "v") for i in range(101)]), "send")
    k["header 70000"] = lambda: (_req(headers=[("X", "y" * 70000)]), "send")
    k["header no colon"] = lambda: (b"GET /tm.json HTTP/1.0\r\nnocolonhere\r\n\r\n", "send")
    k["header folded"] = lambda: (b"GET /tm.json HTTP/1.0\r\nX-A: 1\r\n  continued\r\n\r\n", "send")
    k["header NUL"] = lambda: (b"GET /tm.json HTTP/1.0\r\nX-A: a\x00b\r\n\r\n", "send")
    k["header binary"] = lambda: (b"GET /tm.json HTTP/1.0\r\nX-A: " + rng.randbytes(40).replace(b"\n", b"") + b"\r\n\r\n", "send")
    k["content-length huge"] = lambda: (_req(headers=[("Content-Length", "9" * 40)]), "send")
    k["chunked GET"] = lambda: (_req(headers=[("Transfer-Encoding", "chunked")]) + b"5\r\nhello\r\n0\r\n\r\n", "send")
    k["expect 100"] = lambda: (_req(version="HTTP/1.1", headers=[("Expect", "100-continue"), ("Host", "x")]), "send")
    k["keep-alive pipelined"] = lambda: (_req(version="HTTP/1.1", headers=[("Host", "x"), ("Connection", "keep-alive")]) * 3, "send")
    k["if-modified-since bad"] = lambda: (_req(headers=[("If-Modified-Since", rng.choice(["yesterday", "", "Thu, 99 Foo 1 99:99:99 GMT"]))]), "send")
    k["origin preflight"] = lambda: (_req("OPTIONS", path(), headers=[("Origin", "http://evil"), ("Access-Control-Request-Method", "DELETE"), ("Access-Control-Request-Headers", "x-" * 500)]), "send")
    k["cookie huge"] = lambda: (_req(headers=[("Cookie", "a=" + "c" * 60000)]), "send")
    k["host garbage"] = lambda: (_req(headers=[("Host", "\x7f" * 50)]), "send")
    k["lf only"] = lambda: (b"GET /tm.json HTTP/1.0\n\n", "send")
    k["cr only"] = lambda: (b"GET /tm.json HTTP/1.0\r\r", "send_close")
    k["empty lines"] = lambda: (b"\r\n" * rng.randint(1, 20), "send_close")
    k["garbage"] = lambda: (rng.randbytes(rng.randint(1, 2000)), "send_close")
    k["garbage line"] = lambda: (rng.randbytes(200).replace(b"\n", b"") + b"\r\n\r\n", "send")
    k["1MB no newline"] = lambda: (b"G" * 1_000_000, "send_close")
    k["tls hello"] = lambda: (bytes.fromhex("16030100a5010000a10303") + rng.randbytes(160), "send_close")
    k["half request then close"] = lambda: (_req()[: rng.randint(1, 20)], "send_close")
    k["half close after request"] = lambda: (_req("GET", path()), "send_shut")
    k["slowloris"] = lambda: (_req(), "slow")
    k["idle"] = lambda: (b"", "idle")
    k["partial then stall"] = lambda: (b"GET /tm.json HTTP/1.0\r\nX-A: 1\r\n", "stall")
    k["reset mid-body"] = lambda: (_req("GET", "/ds/0/0/0.mp4"), "reset")
    return k


def _exchange(port, data: bytes, how: str, rng) -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        try:
            if how == "slow":
                for i in range(len(data)):
                    s.sendall(data[i:i + 1])
                    time.sleep(HEADER / 6)
            elif how == "idle":
                pass
            elif how == "reset":
                s.sendall(data)
                s.recv(100)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
                return b"RESET"
            else:
                s.sendall(data)
                if how == "send_shut":
                    s.shutdown(socket.SHUT_WR)
                elif how == "send_close":
                    s.shutdown(socket.SHUT_WR)
        except OSError:
            pass                                    # the server answered early and closed: read it
        chunks = []
        try:
            while chunk := s.recv(65536):
                chunks.append(chunk)
        except ConnectionResetError:
            pass
        return b"".join(chunks)


def _check(answer: bytes, how: str, name: str):
    """The answer's status (or 'closed'), after checking it is a valid one."""
    assert SECRET not in answer, name
    if answer == b"RESET":
        return "reset"
    if not answer:
        # Only a request that never completed may be closed without an answer.
        assert how in ("idle", "send_close", "stall", "slow"), name
        return "closed"
    m = STATUS.match(answer)
    assert m, (name, answer[:80])
    code = int(m[1])
    assert code in VALID, (name, answer[:200])
    return code


def test_server_fuzz(site):
    rng = random.Random(16_7)
    table = kinds(rng)
    names = sorted(table)
    assert len(names) >= 55
    outcomes: dict[str, Counter] = {n: Counter() for n in names}
    n = fuzz_tries(400)
    slow = {"slowloris", "idle", "partial then stall"}
    t0 = time.monotonic()
    for i in range(n):
        name = names[i % len(names)] if i < len(names) else rng.choice(names)
        if name in slow and i >= len(names) and rng.random() < 0.7:
            name = "path"                      # the timeouts' kinds cost ~1 s each: fewer of them
        data, how = table[name]()
        start = time.monotonic()
        answer = _exchange(site.server_port, data, how, rng)
        assert time.monotonic() - start < 10 * HEADER + 2, name          # no hang past a bound
        outcomes[name][_check(answer, how, name)] += 1
        if i % 25 == 0:                            # still up and serving
            plain = _exchange(site.server_port, _req(), "send", rng)
            assert plain.startswith(b"HTTP/1.0 200 ") and plain.endswith(b'{"datasets": []}')
    time.sleep(HEADER + 0.5)
    assert site.errors == [], site.errors
    assert site.active() == 0
    assert threading.active_count() < 40
    plain = _exchange(site.server_port, _req(), "send", rng)
    assert plain.startswith(b"HTTP/1.0 200 ")
    total = Counter()
    for c in outcomes.values():
        total.update(c)
    print(f"\nserver fuzz: {n} tries of {len(names)} kinds in {time.monotonic() - t0:.1f} s; "
          f"outcomes {dict(sorted(total.items(), key=str))}; server counts {site.counts}")
    for name in names:
        print(f"  {name:28s} {dict(outcomes[name])}")
