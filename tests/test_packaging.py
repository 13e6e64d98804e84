"""The Dockerfile against the project it packages (no Docker engine on these machines to build it).

What can drift silently: an extra the image installs that ``pyproject.toml`` no longer defines (pip
only warns), a directory it copies that was renamed, the command it starts.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _dockerfile() -> str:
    return (ROOT / "Dockerfile").read_text(encoding="utf-8")


def _pyproject() -> dict[str, object]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_the_image_installs_extras_the_project_defines() -> None:
    extras = set(_pyproject()["project"]["optional-dependencies"])  # type: ignore[index]
    groups = re.findall(r"pip install '\.\[([^\]]*)\]'", _dockerfile())
    asked = [e.strip() for group in groups for e in group.split(",")]
    assert asked, "the Dockerfile installs no extras: CommonRoad import would be missing from the image"
    assert set(asked) <= extras, f"extras not in pyproject.toml: {set(asked) - extras}"
    assert "commonroad" in asked  # the designer's Library tab and POST /api/scenarios/import need it


def test_the_image_copies_what_exists_and_starts_the_service() -> None:
    text = _dockerfile()
    for src in re.findall(r"^COPY (\S+) \./", text, flags=re.M):
        assert (ROOT / src).exists(), f"COPY {src}: no such path in the project"
    scripts = _pyproject()["project"]["scripts"]  # type: ignore[index]
    cmd = re.search(r'^CMD \["([^"]+)", "([^"]+)"\]', text, flags=re.M)
    assert cmd is not None and cmd.group(1) in scripts and cmd.group(2) == "serve"
