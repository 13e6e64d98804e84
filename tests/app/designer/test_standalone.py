"""``python -m app.designer`` as a real process: the page and the viser client are served, offline."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
import urllib.request

from .conftest import ROOT


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str, timeout: float = 30.0) -> str:
    deadline = time.monotonic() + timeout
    while True:
        try:
            with urllib.request.urlopen(url, timeout=5) as r:
                return r.read().decode("utf-8", "replace")
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_standalone_entry_point_serves_page_and_client() -> None:
    port = _free_port()
    vport = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.designer", "--port", str(port), "--viser-port", str(vport)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        page = _get(f"http://127.0.0.1:{port}/")
        assert "csplan designer" in page and "?websocket=" in page
        client = _get(f"http://127.0.0.1:{vport}/")
        assert "<html" in client.lower() and len(client) > 100_000  # viser's single-file client
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=20)
    assert f"viser on {vport}" in out
