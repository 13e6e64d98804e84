"""Hostile CommonRoad files, as issue 24 builds them: a CommonRoad file declaring another encoding,
a long comment, then a 10-level "lol" entity DTD whose last entity stands in a ``<type>``, encoded as
declared.  Expanded, ``&lol9;`` is 10**9 x "lol": about 0.7 GB held by the parser before its
amplification limit refuses it."""

from __future__ import annotations

import re

COMMENT_CHARS = 480_000
ENCODINGS = {
    # name: (declared encoding, codec, byte-order mark written before the text)
    "UTF-16": ("UTF-16", "utf-16", ""),  # Python's utf-16 writes its own BOM (little-endian here)
    "UTF-16 without a BOM": ("UTF-16", "utf-16-le", ""),
    "UTF-16LE with a BOM": ("UTF-16LE", "utf-16-le", "\ufeff"),
    "UTF-16BE with a BOM": ("UTF-16BE", "utf-16-be", "\ufeff"),
    "UTF-8": ("UTF-8", "utf-8", ""),
    "UTF-8 with a BOM": ("UTF-8", "utf-8", "\ufeff"),
}


def lol_dtd(levels: int = 10) -> str:
    """``<!DOCTYPE commonRoad [...]>`` with ``lol`` and ``lol1`` .. ``lol{levels-1}``, each ten of the one before."""
    lines = ['<!ENTITY lol "lol">']
    for i in range(1, levels):
        before = "lol" if i == 1 else f"lol{i - 1}"
        lines.append(f'<!ENTITY lol{i} "{f"&{before};" * 10}">')
    return "<!DOCTYPE commonRoad [\n" + "\n".join(lines) + "\n]>\n"


def billion_laughs(base: str, declared: str = "UTF-16", comment_chars: int = COMMENT_CHARS) -> str:
    """``base`` (a CommonRoad file) declaring ``declared``, with the comment and the DTD after its
    declaration and ``&lol9;`` as its first ``<type>``."""
    body = re.sub(r"^<\?xml[^>]*\?>\s*", "", base)
    body = re.sub(r"<type>[^<]*</type>", "<type>&lol9;</type>", body, count=1)
    return (f'<?xml version="1.0" encoding="{declared}"?>\n<!--{"x" * comment_chars}-->\n'
            + lol_dtd() + body)


def encoded(base: str, encoding: str, comment_chars: int = COMMENT_CHARS) -> bytes:
    """The hostile file of ``base`` in one of :data:`ENCODINGS`."""
    declared, codec, bom = ENCODINGS[encoding]
    return (bom + billion_laughs(base, declared, comment_chars)).encode(codec)
