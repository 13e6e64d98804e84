"""The start page (``static/index.html``) with the designer's port written into it.

The page frames the designer from that port on the page's own host. Its ``?viser_port=`` parameter
is honoured only when it names that same port, so a link cannot point the page at another host
or frame another service of the host.
"""

from __future__ import annotations

from pathlib import Path

PORT_TAG = '<meta name="csplan-viser-port" content="">'


def start_page(static_dir: Path, designer_port: int) -> str | None:
    """The page pointed at ``designer_port``; None when ``static_dir`` has no ``index.html``."""
    page = Path(static_dir) / "index.html"
    if not page.is_file():
        return None
    return page.read_text(encoding="utf-8").replace(
        PORT_TAG, f'<meta name="csplan-viser-port" content="{int(designer_port)}">')
