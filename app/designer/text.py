"""User strings (scenario names, obstacle ids, file names, error messages quoting them) shown as
text in the designer's widgets.

viser renders a markdown widget's content with GitHub-flavoured markdown and passes raw HTML in
it to the browser unsanitised (``<script>`` in an ``<iframe srcdoc>`` runs), and an HTML widget's
content is set as ``innerHTML``.  Every user string therefore goes into markdown through
:func:`md_text` (into a code block through :func:`md_code_block`) and into HTML through
:func:`html_text`, at the place where it is inserted, so that our own markup around it stays markup.

Labels, button labels, hints, dropdown options, notifications and 3D scene labels are text in
viser's client (React text nodes and a glyph atlas): they take the string as it is.
"""

from __future__ import annotations

import html
import re
from collections.abc import Iterable

_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;"}
"""The HTML special characters become character references: markdown decodes them to text."""
_PUNCTUATION = frozenset("!#$%()*+,-./:;=?@[\\]^_`{|}~")
"""Every other ASCII punctuation character is backslash-escaped: CommonMark then reads it as
itself, so no emphasis, link, image, autolink (``www.``, ``http://``, ``a@b.c``), table cell,
strikethrough, heading, list or block quote can start from the user's characters."""
_LINE_BREAKS = re.compile(r"\r\n|[\r\n\v\f\x1c-\x1e\x85\u2028\u2029]")
_CONTROLS = re.compile(r"[\x00-\x08\x0e-\x1b\x1f\x7f]")


def md_text(value: object) -> str:
    """``value`` (any object: its ``str``) as literal text inside markdown, on one line.

    Line breaks become spaces (a new line could start a block of the markdown around it) and
    control characters are dropped."""
    s = _CONTROLS.sub("", _LINE_BREAKS.sub(" ", str(value))).replace("\t", " ")
    return "".join(_ENTITIES.get(c) or ("\\" + c if c in _PUNCTUATION else c) for c in s)


def md_problems(problems: Iterable[tuple[str, str]]) -> str:
    """A :class:`planner.ScenarioError`'s ``(field, message)`` pairs as one line of markdown."""
    return "; ".join(f"{md_text(field)}: {md_text(message)}" for field, message in problems)


def md_code_block(text: str) -> str:
    """``text`` (many lines) as a fenced code block shown as it is: the fence is longer than any
    run of backticks in ``text``, so no line of it can close the block early."""
    longest = max((len(run) for run in re.findall(r"`+", text)), default=0)
    fence = "`" * max(3, longest + 1)
    return f"{fence}\n{_CONTROLS.sub('', text)}\n{fence}"


def html_text(value: object) -> str:
    """``value`` as literal text inside HTML (element content or a quoted attribute)."""
    return html.escape(str(value), quote=True)
