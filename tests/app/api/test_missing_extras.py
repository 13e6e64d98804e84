"""A service without an optional extra answers 501 naming the extra to install.

The service runs in a fresh interpreter whose import system refuses ``commonroad`` and ``distributed``
(a ``sitecustomize`` on its path, so every process it starts lacks them too): an environment without
the extras ``commonroad`` and ``dask``, beside the test environment that has them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]

BLOCKER = '''
import importlib.abc
import sys

MISSING = ("commonroad", "distributed")


class _Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in MISSING:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _Missing())
'''

SERVICE = '''
import json, sys
from pathlib import Path
from fastapi.testclient import TestClient
from app.main import create_app
from app.api.routes.commonroad import EXAMPLE_XML
from tests.app.api.conftest import make_settings, street

tmp = Path(sys.argv[1])
out = {}
try:
    import commonroad  # noqa: F401
    out["commonroad_importable"] = True
except ImportError:
    out["commonroad_importable"] = False
with TestClient(create_app(make_settings(tmp, dask_scheduler="tcp://127.0.0.1:9"))) as c:
    out["health"] = c.get("/api/health").status_code
    out["plans"] = c.get("/api/health").json()["plans"]
    before = c.get("/api/scenarios").json()["total"]
    r = c.post("/api/commonroad/export", json={"scenario": street()})
    out["export"] = [r.status_code, r.json()]
    r = c.post("/api/scenarios/import", content=EXAMPLE_XML, headers={"Content-Type": "application/xml"})
    out["import"] = [r.status_code, r.json()]
    r = c.post("/api/sweeps", json={"scenario": street(), "axes": [
        {"path": "obstacles.ped.severity", "values": [10, 20]}]})
    out["sweep"] = [r.status_code, r.json()]
    out["library"] = [before, c.get("/api/scenarios").json()["total"]]
    out["plan"] = c.post("/api/plan", json={"scenario": street()}).status_code
    spec = c.get("/api/openapi.json").json()["paths"]
    out["documented"] = {p: sorted(spec[p]["post"]["responses"]) for p in
                         ("/api/commonroad/export", "/api/scenarios/import", "/api/sweeps")}
print(json.dumps(out))
'''


def _without_extras(tmp_path: Path) -> dict:
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(textwrap.dedent(BLOCKER))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
    proc = subprocess.run([sys.executable, "-c", SERVICE, str(tmp_path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_missing_extra_answers_501_naming_it(tmp_path: Path) -> None:
    got = _without_extras(tmp_path)
    assert got["commonroad_importable"] is False
    assert got["health"] == 200 and got["plan"] == 200  # the rest of the service works
    assert got["plans"].startswith("local: the Dask cluster tcp://127.0.0.1:9 is unreachable (MissingExtra")
    for route in ("export", "import"):
        status, body = got[route]
        assert status == 501, (route, body)
        assert body["extra"] == "commonroad"
        assert "pip install 'csplan[commonroad]'" in body["detail"]
    status, body = got["sweep"]
    assert status == 501, body
    assert body["extra"] == "dask" and "pip install 'csplan[dask]'" in body["detail"]
    assert "CSPLAN_DASK_SCHEDULER" in body["detail"]
    before, after = got["library"]
    assert after == before  # the refused import saved nothing
    for path, statuses in got["documented"].items():
        assert "501" in statuses, path
