"""``csplan serve`` as a real process starts the designer beside the API and points ``/`` at it."""

from __future__ import annotations

import re
from pathlib import Path

import httpx

from tests.app.api.test_server import serve


def test_serve_starts_the_designer_and_serves_its_page(tmp_path: Path) -> None:
    with serve(tmp_path, tmp_path / "db.sqlite3", CSPLAN_DESIGNER="true") as (base, _):
        page = httpx.get(f"{base}/", timeout=10)
        assert page.status_code == 200 and "text/html" in page.headers["content-type"]
        found = re.search(r'<meta name="csplan-viser-port" content="(\d+)">', page.text)
        assert found, "the page must carry the designer's bound port"
        port = int(found.group(1))
        api_port = int(base.rsplit(":", 1)[1])
        assert port != api_port
        client = httpx.get(f"http://127.0.0.1:{port}/", timeout=10)  # viser's own client page
        assert client.status_code == 200 and "<html" in client.text.lower()


def test_serve_without_the_designer_sends_root_to_the_docs(tmp_path: Path) -> None:
    with serve(tmp_path, tmp_path / "db.sqlite3") as (base, _):  # CSPLAN_DESIGNER=false
        r = httpx.get(f"{base}/", timeout=10, follow_redirects=False)
        assert r.status_code in (302, 307) and r.headers["location"] == "/docs"
