"""viser's web client as the designer serves it: with a Content-Security-Policy that lets the page
talk only to the server it came from.

viser's client takes the websocket to connect to from its URL (``?websocket=``, and
``?playbackPath=`` for a recording). Without a policy, a link to the designer's own port could point
the page at another server, whose markdown would then run script on the designer's origin (a fake
"enter the facilitator token" prompt, say). With ``connect-src 'self'`` the browser refuses any
connection but to the page's own host and port.

viser 1.1 serves its client from a folder fixed when the server is made, and sets no headers of
its own, so the policy goes into a copy of the client's ``index.html`` as a ``<meta>`` tag, and
:func:`viser_server` makes the ``viser.ViserServer`` serve that copy.
"""

from __future__ import annotations

import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import viser
import viser.infra

POLICY = "connect-src 'self' blob: data:; form-action 'none'; base-uri 'none'"
"""Only the page's own websocket (and in-page blobs); no form posts or base URL elsewhere."""

_lock = threading.Lock()
_root: Path | None = None


def client_root() -> Path:
    """A folder with viser's client page carrying :data:`POLICY` (made once per process)."""
    global _root
    with _lock:
        if _root is None:
            page = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
            html = page.read_text(encoding="utf-8")
            meta = f'<meta http-equiv="Content-Security-Policy" content="{POLICY}" />'
            if "<head>" not in html:
                raise RuntimeError(f"viser's client page {page} has no <head>: cannot add its security policy")
            folder = Path(tempfile.mkdtemp(prefix="csplan-viser-client-"))
            (folder / "index.html").write_text(html.replace("<head>", "<head>\n    " + meta, 1), encoding="utf-8")
            _root = folder
        return _root


@contextmanager
def _serving_from(root: Path) -> Iterator[None]:
    original = viser.infra.WebsockServer

    def make(*args: Any, **kwargs: Any) -> Any:
        kwargs["http_server_root"] = root
        return original(*args, **kwargs)

    viser.infra.WebsockServer = make  # type: ignore[assignment,misc]
    try:
        yield
    finally:
        viser.infra.WebsockServer = original  # type: ignore[misc]


_making = threading.Lock()


def viser_server(**kwargs: Any) -> viser.ViserServer:
    """``viser.ViserServer(**kwargs)`` serving the client page of :func:`client_root`."""
    root = client_root()
    with _making, _serving_from(root):
        return viser.ViserServer(**kwargs)
