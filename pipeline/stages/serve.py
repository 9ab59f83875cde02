"""``pipeline serve FOLDER``: an output folder (a Time Machine, a still) served on localhost
(``pipeline.serve.make_server``)."""
from __future__ import annotations

from pathlib import Path

from ..serve import make_server


def add_arguments(parser) -> None:
    parser.add_argument("directory", help="the output folder, e.g. a Time Machine")
    parser.add_argument("--port", type=int, default=8000)
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (127.0.0.1 by default: this machine only)")
    parser.add_argument("--no-cors", dest="cors", action="store_false",
                        help="do not send Access-Control-Allow-Origin (on by default, so a viewer on "
                             "another origin can load this output)")
    parser.add_argument("--max-connections", type=int, default=64,
                        help="connections served at once (more get 503); default 64")
    parser.add_argument("--timeout", type=float, default=15.0,
                        help="seconds an idle connection is kept open; default 15")
    parser.add_argument("--verbose", action="store_true", help="log every request")


def run(args) -> int:
    server = make_server(args.directory, args.host, args.port, args.verbose, cors=args.cors,
                         max_connections=args.max_connections, idle_timeout=args.timeout,
                         header_timeout=max(args.timeout, 1.0) * 4 / 3)
    root = Path(args.directory)
    page = "" if (root / "index.html").exists() else "still.html" if (root / "still.html").exists() else ""
    shown = f"[{args.host}]" if ":" in args.host else args.host
    print(f"serving {root} at http://{shown}:{server.server_port}/{page}  (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
    return 0

