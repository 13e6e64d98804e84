"""User strings in figures drawn as typed.

matplotlib reads a ``$`` pair in any text as mathtext (``$\\frac{a}{b}$`` becomes a fraction, an
unknown ``$\\command$`` makes the figure fail to save) and, under ``text.usetex``, hands the
whole text to LaTeX.  Every text artist that carries a user string (a scenario's name, an
obstacle's id, a comparison's name, a manoeuvre class) is therefore drawn with math parsing and
TeX off: pass :data:`AS_TYPED` to the call that makes it, or give the artists to :func:`as_typed`.
Our own labels that use mathtext (the service's colour-bar label) keep it.
"""

from __future__ import annotations

from typing import Any

from matplotlib.legend import Legend
from matplotlib.text import Text

AS_TYPED: dict[str, Any] = {"parse_math": False, "usetex": False}
"""Keyword arguments of ``ax.text``, ``ax.annotate``, ``ax.set_title``, ``ax.set_xlabel``, ...:
the text is drawn character for character."""


def as_typed(*artists: Text | Legend | None) -> None:
    """Draw these texts (a legend: all its entries and its title) character for character."""
    for artist in artists:
        if artist is None:
            continue
        texts = [*artist.get_texts(), artist.get_title()] if isinstance(artist, Legend) else [artist]
        for text in texts:
            text.set_parse_math(False)
            text.set_usetex(False)
