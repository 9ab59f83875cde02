"""`pipeline serve`: MIME types and HTTP Range requests (what MP4 seeking in a browser needs)."""
from __future__ import annotations

import urllib.error
import urllib.request

import pytest

from pipeline import cli
from pipeline.serve import serve_in_thread


@pytest.fixture()
def server(tmp_path):
    (tmp_path / "ds" / "0" / "0").mkdir(parents=True)
    (tmp_path / "ds" / "0" / "0" / "0.mp4").write_bytes(bytes(range(256)) * 40)       # 10240 bytes
    (tmp_path / "a.dzi").write_text("<Image/>")
    (tmp_path / "tm.json").write_text("{}")
    srv = serve_in_thread(tmp_path)
    yield f"http://127.0.0.1:{srv.server_port}"
    srv.shutdown()
    srv.server_close()


def get(url, range_=None):
    req = urllib.request.Request(url, headers={"Range": range_} if range_ else {})
    with urllib.request.urlopen(req) as resp:
        return resp.status, resp.headers, resp.read()       # headers: case-insensitive


def test_range_requests(server):
    url = f"{server}/ds/0/0/0.mp4"
    status, headers, body = get(url)
    assert status == 200 and len(body) == 10240 and headers["Accept-Ranges"] == "bytes"
    assert headers["Content-Type"] == "video/mp4"
    status, headers, body = get(url, "bytes=100-355")
    assert status == 206 and body == bytes(range(100, 256)) + bytes(range(0, 100))
    assert headers["Content-Range"] == "bytes 100-355/10240" and headers["Content-Length"] == "256"
    status, headers, body = get(url, "bytes=10000-")
    assert status == 206 and len(body) == 240 and headers["Content-Range"] == "bytes 10000-10239/10240"
    status, _, body = get(url, "bytes=-16")
    assert status == 206 and body == bytes(range(240, 256))
    with pytest.raises(urllib.error.HTTPError) as err:
        get(url, "bytes=20000-")
    assert err.value.code == 416 and err.value.headers["Content-Range"] == "bytes */10240"


def test_mime_types_and_missing_files(server):
    assert get(f"{server}/a.dzi")[1]["Content-Type"] == "application/xml"
    assert get(f"{server}/tm.json")[1]["Content-Type"] == "application/json"
    with pytest.raises(urllib.error.HTTPError) as err:
        get(f"{server}/nope.mp4", "bytes=0-10")
    assert err.value.code == 404


def test_serve_refuses_a_missing_folder(tmp_path, capsys):
    assert cli.main(["serve", str(tmp_path / "nothing"), "--port", "0"]) == 2
    assert "nothing: no such folder" in capsys.readouterr().err


# ---- safety (issue 16 item 7) and CORS, port in use (issue 14) --------------------------------
import socket
import threading
import time

from pipeline.serve import make_server


def raw(port, data: bytes, timeout=5.0) -> bytes:
    """Send raw bytes, read the whole answer (the server closes: HTTP/1.0)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(data)
        chunks = []
        while chunk := s.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def status_of(answer: bytes) -> int:
    return int(answer.split(b" ", 2)[1])


@pytest.fixture()
def site(tmp_path):
    root = tmp_path / "out"
    (root / "sub").mkdir(parents=True)
    (root / "tm.json").write_text('{"ok": 1}')
    (root / "sub" / "a.txt").write_text("inside")
    (root / "leak.txt").symlink_to("/etc/passwd")
    (root / "r").symlink_to("/")
    (root / "up").symlink_to(tmp_path)
    (tmp_path / "secret.txt").write_text("outside")
    (root / "inner").symlink_to(root / "sub")              # a link that stays inside is fine
    srv = serve_in_thread(root, idle_timeout=1.0, header_timeout=1.5)
    yield root, srv
    srv.shutdown()
    srv.server_close()


def test_symlinks_out_of_the_root_are_refused(site):
    root, srv = site
    port = srv.server_port
    for path in ("/leak.txt", "/r/etc/passwd", "/r/", "/up/secret.txt", "/sub/../up/secret.txt",
                 "/%2e%2e/secret.txt", "/..%2fsecret.txt", "/sub/..%2f..%2fsecret.txt"):
        answer = raw(port, f"GET {path} HTTP/1.0\r\n\r\n".encode())
        assert status_of(answer) in (403, 404), path
        assert b"root:" not in answer and b"outside" not in answer, path
    assert raw(port, b"GET /inner/a.txt HTTP/1.0\r\n\r\n").endswith(b"inside")
    assert srv.errors == []


def test_no_directory_listings(site):
    root, srv = site
    assert status_of(raw(srv.server_port, b"GET /sub/ HTTP/1.0\r\n\r\n")) == 404
    (root / "evil.example" / "sub").mkdir(parents=True)
    answer = raw(srv.server_port, b"GET //evil.example/sub HTTP/1.0\r\n\r\n")
    assert status_of(answer) == 301 and b"Location: /evil.example/sub/\r\n" in answer   # never //host
    (root / "sub" / "index.html").write_text("<p>page</p>")
    assert raw(srv.server_port, b"GET /sub/ HTTP/1.0\r\n\r\n").endswith(b"<p>page</p>")


def test_malformed_requests_get_clean_4xx(site):
    root, srv = site
    port = srv.server_port
    cases = {b"GET /tm.json%00.png HTTP/1.0\r\n\r\n": 400,
             b"GET /tm\x00.json HTTP/1.0\r\n\r\n": 400,
             b"GET /%ff%fe HTTP/1.0\r\n\r\n": 400,
             b"GET /tm.json HTTP/1.0\r\nRange: bytes=" + b"9" * 4300 + b"-\r\n\r\n": 400,
             b"GET /tm.json HTTP/1.0\r\nRange: bytes=-" + b"1" * 4300 + b"\r\n\r\n": 400,
             b"GET /tm.json HTTP/1.0\r\nRange: bytes=0-1,3-4\r\n\r\n": 400,
             b"GET /tm.json HTTP/1.0\r\nRange: bytes=5-2\r\n\r\n": 416,
             b"GET http://x/tm.json HTTP/1.0\r\n\r\n": 400,
             b"BREW /tm.json HTTP/1.0\r\n\r\n": 501,
             b"POST /tm.json HTTP/1.0\r\nContent-Length: 3\r\n\r\nabc": 501,
             b"GET /" + b"a" * 70000 + b" HTTP/1.0\r\n\r\n": 414,
             b"GET /tm.json HTTP/1.0\r\nX: " + b"y" * 70000 + b"\r\n\r\n": 431,
             b"GET /tm.json HTTP/9.9\r\n\r\n": 505,
             b"GARBAGE\r\n\r\n": 400}
    for request, expected in cases.items():
        assert status_of(raw(port, request)) == expected, request[:60]
    assert srv.errors == [] and srv.counts["error"] == 0


def test_cors_headers_and_preflight(site):
    root, srv = site
    url = f"http://127.0.0.1:{srv.server_port}"
    req = urllib.request.Request(url + "/tm.json", headers={"Origin": "http://127.0.0.1:1"})
    with urllib.request.urlopen(req) as resp:
        assert resp.headers["Access-Control-Allow-Origin"] == "*"
        assert "Content-Range" in resp.headers["Access-Control-Expose-Headers"]
    req = urllib.request.Request(url + "/tm.json", method="OPTIONS",
                                 headers={"Origin": "http://127.0.0.1:1", "Access-Control-Request-Method": "GET",
                                          "Access-Control-Request-Headers": "range"})
    with urllib.request.urlopen(req) as resp:
        assert resp.status == 204 and resp.headers["Access-Control-Allow-Origin"] == "*"
        assert "GET" in resp.headers["Access-Control-Allow-Methods"]
        assert "Range" in resp.headers["Access-Control-Allow-Headers"]
    off = serve_in_thread(root, cors=False)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{off.server_port}/tm.json") as resp:
            assert resp.headers["Access-Control-Allow-Origin"] is None
    finally:
        off.shutdown()
        off.server_close()


def test_binds_loopback_by_default(tmp_path):
    srv = make_server(tmp_path, port=0)
    try:
        assert srv.server_address[0] == "127.0.0.1"
    finally:
        srv.server_close()


def test_a_taken_port_is_one_clear_line(tmp_path, capsys):
    busy = make_server(tmp_path, port=0)
    try:
        assert cli.main(["serve", str(tmp_path), "--port", str(busy.server_port)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "Traceback" not in err
        assert f"127.0.0.1:{busy.server_port}: port {busy.server_port} is already in use; try --port " in err
        suggested = int(err.rsplit(" ", 1)[1])
        assert suggested != busy.server_port and make_server(tmp_path, port=suggested).server_close() is None
    finally:
        busy.server_close()


def test_idle_connections_time_out_and_threads_stay_bounded(tmp_path):
    """3000 idle connections: at most max_connections threads, the rest answered 503 at once,
    every one closed by the server within the idle timeout, and a real request served after."""
    (tmp_path / "tm.json").write_text("{}")
    srv = serve_in_thread(tmp_path, max_connections=32, idle_timeout=1.0, header_timeout=1.5)
    threads_before = threading.active_count()
    socks = []
    t_start = time.monotonic()
    try:
        for _ in range(3000):
            socks.append(socket.create_connection(("127.0.0.1", srv.server_port), timeout=10))
        t_connect = time.monotonic() - t_start
        time.sleep(0.3)
        assert threading.active_count() - threads_before <= 32
        assert srv.active() <= 32
        t0 = time.monotonic()
        answers = {}
        for s in socks:                       # every connection gets closed by the server: 503 or EOF
            data = b""
            while chunk := s.recv(4096):
                data += chunk
            answers[data[:12]] = answers.get(data[:12], 0) + 1
        assert time.monotonic() - t0 < 10
        assert sum(answers.values()) == 3000 and set(answers) <= {b"", b"HTTP/1.0 503"}
        assert answers.get(b"HTTP/1.0 503", 0) >= 1000     # beyond the slots: refused at once
        assert srv.counts["busy"] == answers[b"HTTP/1.0 503"]
        print(f"3000 idle connections: {answers}, connect {t_connect:.1f} s, all closed {time.monotonic() - t0:.1f} s")
    finally:
        for s in socks:
            s.close()
    time.sleep(0.3)
    assert srv.active() == 0
    with urllib.request.urlopen(f"http://127.0.0.1:{srv.server_port}/tm.json", timeout=5) as resp:
        assert resp.status == 200
    assert srv.errors == []
    srv.shutdown()
    srv.server_close()


def test_slowloris_is_cut_at_the_header_deadline(tmp_path):
    (tmp_path / "tm.json").write_text("{}")
    srv = serve_in_thread(tmp_path, idle_timeout=1.0, header_timeout=1.5)
    try:
        with socket.create_connection(("127.0.0.1", srv.server_port), timeout=5) as s:
            t0 = time.monotonic()
            s.sendall(b"GET /tm.json HTTP/1.0\r\n")
            closed = False
            for i in range(40):                     # one header byte every 0.3 s: never idle 1 s
                try:
                    s.sendall(b"X")
                except OSError:
                    closed = True
                    break
                time.sleep(0.3)
                s.setblocking(False)
                try:
                    if s.recv(1) == b"":
                        closed = True
                        break
                except BlockingIOError:
                    pass
                finally:
                    s.setblocking(True)
            assert closed and time.monotonic() - t0 < 4
        assert srv.counts["timed_out"] >= 1 and srv.errors == []
    finally:
        srv.shutdown()
        srv.server_close()
