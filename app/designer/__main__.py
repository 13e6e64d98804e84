"""Run the designer alone: ``python -m app.designer [--host H] [--port P] [--viser-port V]``.

Serves ``static/index.html`` on P and the viser designer on V (default P + 1), planning in a local
thread pool over the built-in scenarios (saves stay in memory).  ``csplan serve`` is the real thing.
"""

from __future__ import annotations

import argparse
import functools
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from app.designer.panels import sweep_panels
from app.designer.seams import FileLibrary, LocalPlanner
from app.designer.server import DesignerServer
from app.designer.sweeping import SweepRunner
from app.start_page import start_page

ROOT = Path(__file__).resolve().parents[2]


class _StaticHandler(SimpleHTTPRequestHandler):
    designer_port: int | None = None

    def log_message(self, format: str, *args: object) -> None:  # quiet
        pass

    def do_GET(self) -> None:
        html = start_page(Path(self.directory), self.designer_port) \
            if self.designer_port is not None and self.path.split("?")[0] in ("/", "/index.html") else None
        if html is None:
            super().do_GET()
            return
        body = html.encode("utf-8")
        self.send_response(200)
        self.send_header("Content-Type", "text/html; charset=utf-8")
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)


def serve_static(host: str, port: int, folder: Path = ROOT / "static",
                 designer_port: int | None = None) -> ThreadingHTTPServer:
    """Serve ``folder`` (index.html at /, pointed at ``designer_port`` when given) in a background thread."""
    handler = type("StartPageHandler", (_StaticHandler,), {"designer_port": designer_port})
    httpd = ThreadingHTTPServer((host, port), functools.partial(handler, directory=str(folder)))
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    return httpd


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m app.designer", description=__doc__.split("\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=8000, help="port of the page (static/index.html)")
    ap.add_argument("--viser-port", type=int, default=None, help="port of the designer (default: port + 1)")
    ap.add_argument("--scenario", default="scenario1", help="library id shown first")
    ap.add_argument("--workers", type=int, default=1)
    a = ap.parse_args(argv)
    planner = LocalPlanner(workers=a.workers)
    designer = DesignerServer(planner, FileLibrary(ROOT / "scenarios"), host=a.host,
                              port=a.viser_port or a.port + 1, default_scenario=a.scenario,
                              panels=sweep_panels(SweepRunner(workers=a.workers)))
    vport = designer.start()
    httpd = serve_static(a.host, a.port, designer_port=vport)
    print(f"csplan designer: http://{a.host}:{a.port}/  (viser on {vport}); Ctrl-C stops")
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        httpd.shutdown()
        designer.stop()
        planner.shutdown()


if __name__ == "__main__":
    main()
