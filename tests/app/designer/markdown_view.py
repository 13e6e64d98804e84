"""What a markdown widget's content shows: rendered as viser's client renders it (CommonMark with
GitHub's tables and strikethrough, raw HTML passed through), read back as elements and text.

markdown-it-py comes with viser (viser → rich → markdown-it-py)."""

from __future__ import annotations

from dataclasses import dataclass, field
from html.parser import HTMLParser

from markdown_it import MarkdownIt

RENDERER = MarkdownIt("gfm-like", {"html": True, "linkify": False})

OUR_TAGS = frozenset({"p", "strong", "em", "small", "br", "ul", "ol", "li", "pre", "code", "h3",
                      "table", "thead", "tbody", "tr", "th", "td", "div", "span", "i", "b"})
"""Elements our own markup makes; anything else in a widget came from a user string."""


@dataclass
class View:
    tags: list[str] = field(default_factory=list)
    attributes: list[str] = field(default_factory=list)
    text: str = ""
    rows: list[list[str]] = field(default_factory=list)
    """A table's cells, row by row."""


class _Reader(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.view = View()
        self._parts: list[str] = []
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.view.tags.append(tag)
        self.view.attributes += [name for name, _ in attrs]
        if tag == "tr":
            self.view.rows.append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cell is not None:
            self.view.rows[-1].append(" ".join("".join(self._cell).split()))
            self._cell = None

    def handle_data(self, data: str) -> None:
        self._parts.append(data)
        if self._cell is not None:
            self._cell.append(data)


def html_view(html: str) -> View:
    """The elements, attributes, text (whitespace runs as one space) and table cells of ``html``."""
    reader = _Reader()
    reader.feed(html)
    reader.close()
    reader.view.text = " ".join("".join(reader._parts).split())
    return reader.view


def view(markdown: str) -> View:
    """What ``markdown`` shows (:func:`html_view` of its rendering)."""
    return html_view(RENDERER.render(markdown))


def shown(markdown: str) -> str:
    """The text ``markdown`` shows."""
    return view(markdown).text


def assert_shows_as_text(markdown: str, *user_strings: str, html: bool = False) -> None:
    """``markdown`` (``html=True``: HTML) makes only our own elements (no link, image, frame,
    script, event handler) and shows each user string character for character (whitespace runs,
    line breaks included, as one space)."""
    v = html_view(markdown) if html else view(markdown)
    foreign = sorted(set(v.tags) - OUR_TAGS)
    assert not foreign, f"elements from a user string: {foreign} in {markdown!r}"
    assert not [a for a in v.attributes if a.startswith("on") or a in ("href", "src", "srcdoc")], markdown
    for s in user_strings:
        assert " ".join(s.split()) in v.text, f"{s!r} is not shown as text in {v.text!r}"
