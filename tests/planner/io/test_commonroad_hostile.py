"""Hostile CommonRoad files at the reader (issue 24): a DTD or entity declaration is refused by the
XML parser itself, whatever the encoding and wherever the DTD sits, before anything is expanded.

A byte regex refused ``<!DOCTYPE`` before; a UTF-16 file, or a UTF-8 one whose DTD came after a
comment of more than a megabyte, got past it, and ElementTree expanded the entities to about
0.7 GB before its amplification limit refused the file."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from planner import ScenarioError
from planner.io.commonroad import import_commonroad
from tests.planner.io.hostile_xml import ENCODINGS, billion_laughs, encoded

pytest.importorskip("commonroad", reason="CommonRoad tests need the extra csplan[commonroad]")

ROOT = Path(__file__).resolve().parents[3]
TUTORIAL = (ROOT / "tests" / "data" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml").read_text(encoding="utf-8")
REFUSED = "a CommonRoad file may not declare a DTD or entities (<!DOCTYPE commonRoad ...> found at line 3)"
MAX_GROWTH_MB = 100


@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_a_dtd_is_refused_in_every_encoding(encoding: str) -> None:
    with pytest.raises(ScenarioError) as err:
        import_commonroad(encoded(TUTORIAL, encoding), name="lol.xml")
    assert err.value.problems == [("", REFUSED)] and err.value.source == "lol.xml"


def test_a_dtd_after_a_comment_of_more_than_a_megabyte_is_refused() -> None:
    data = billion_laughs(TUTORIAL, "UTF-8", comment_chars=1_200_000).encode()
    assert data.index(b"<!DOCTYPE") > 1_000_000  # past what the byte regex looked at
    with pytest.raises(ScenarioError) as err:
        import_commonroad(data, name="lol.xml")
    assert err.value.problems == [("", REFUSED)]


@pytest.mark.parametrize(("xml", "line"), [
    # XXE: a local file as an entity
    ('<?xml version="1.0"?>\n<!DOCTYPE c [<!ENTITY e SYSTEM "file:///etc/hostname">]>\n'
     '<commonRoad>&e;</commonRoad>', 2),
    # an external DTD, fetched from a URL by a parser that reads one
    ('<?xml version="1.0"?>\n\n<!DOCTYPE c SYSTEM "http://127.0.0.1:9/x.dtd"><commonRoad/>', 3),
    # a parameter entity that declares another
    ("<!DOCTYPE c [<!ENTITY % p \"<!ENTITY q 'x'>\"> %p;]><commonRoad>&q;</commonRoad>", 1),
], ids=["XXE", "external DTD", "parameter entity"])
def test_external_and_parameter_entities_are_refused_at_the_doctype(xml: str, line: int) -> None:
    with pytest.raises(ScenarioError) as err:
        import_commonroad(xml.encode(), name="xxe.xml")
    assert err.value.problems == [("", "a CommonRoad file may not declare a DTD or entities "
                                       f"(<!DOCTYPE c ...> found at line {line})")]


def test_an_undeclared_entity_and_utf32_are_not_xml() -> None:
    with pytest.raises(ScenarioError, match=r"not XML: undefined entity: line 1"):
        import_commonroad(b'<commonRoad commonRoadVersion="2020a">&q;</commonRoad>', name="u.xml")
    with pytest.raises(ScenarioError, match=r"not XML: not well-formed"):  # expat reads no UTF-32
        import_commonroad(billion_laughs(TUTORIAL, "UTF-32", 100).encode("utf-32"), name="u32.xml")


PEAK_SCRIPT = """
import json, resource, sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from planner import ScenarioError
from planner.io.commonroad import import_commonroad
from tests.planner.io.hostile_xml import ENCODINGS, billion_laughs, encoded
base = Path(sys.argv[2]).read_text(encoding="utf-8")
files = [encoded(base, e) for e in ENCODINGS] + [billion_laughs(base, "UTF-8", 1_200_000).encode()]
import_commonroad(Path(sys.argv[2]), name="warm-up.xml")  # the reader's own memory, before the baseline
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
said = []
for data in files:
    try:
        import_commonroad(data, name="lol.xml")
        said.append("imported")
    except ScenarioError as err:
        said.append(str(err))
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"growth_mb": (after - before) / 1024, "said": said}))
"""


def test_reading_the_hostile_files_keeps_the_memory_of_the_reader_bounded() -> None:
    """In a fresh process (its peak resident memory is its own): every hostile file read after a
    real one raises the peak by less than 100 MB (expanded, one held about 0.7 GB)."""
    tutorial = ROOT / "tests" / "data" / "commonroad" / "ZAM_Tutorial-1_2_T-1.xml"
    out = subprocess.run([sys.executable, "-c", PEAK_SCRIPT, str(ROOT), str(tutorial)], capture_output=True,
                         text=True, timeout=600, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert all(REFUSED in s for s in got["said"]), got["said"]
    assert got["growth_mb"] < MAX_GROWTH_MB, got
