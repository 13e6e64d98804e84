"""The published OpenAPI schema: the service's description, its limits, the errors every JSON body can
meet, the bearer token only when the server asks for one, and the paper's scenarios as examples."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi import FastAPI

from app.schemas import BODY_ERRORS
from app.security import token_required
from app.settings import Settings
from planner import ScenarioError, load_scenario

DESCRIPTION = """
Minimum-collision-severity path planning (Wang & Gerdts) over HTTP.

* **planning**: `POST /api/plan` with a scenario (the file format of `scenarios/*.json`) or a
  library reference; the answer is the planner's result JSON.
* **severity**: the severity map (eq. 6 summed over obstacles) as numbers or PNG; Table 1 presets.
* **scenarios**: a library with revisions (nothing is overwritten), optimistic locking (409) and
  soft delete with undo; the paper's scenarios are read-only built-ins.
* **questionnaires**: pairs of planned paths to choose between, and the severity constants the
  choices imply (each group's ratio to a reference group, with an interval).

Errors: 400 unreadable body, 401/403 library write without the right token (when the server sets
`CSPLAN_API_TOKEN`), 404 unknown id, revision or plan id, 409 stale revision (or undelete of a live
scenario, or `next` of a questionnaire with every pair answered), 413 body too large, 415 body not
sent as `application/json`, 422 invalid input (each item names the field `path` and the rule
`msg`), 503 solve queue full or database down (with `Retry-After`).
"""


def _examples(settings: Settings) -> dict[str, Any]:
    """The paper scenarios (``scenarios/*.json``) as OpenAPI examples."""
    out: dict[str, Any] = {}
    for path in sorted(Path(settings.scenarios_dir).glob("*.json")):
        try:
            sc = load_scenario(path)
        except ScenarioError:
            continue
        out[path.stem] = {"summary": sc.name, "value": sc.to_json_dict()}
    return out


def _add_examples(schema: dict[str, Any], examples: dict[str, Any]) -> None:
    def body(path: str, method: str) -> dict[str, Any] | None:
        op = schema.get("paths", {}).get(path, {}).get(method)
        if not op or "requestBody" not in op:
            return None
        return op["requestBody"]["content"]["application/json"]  # type: ignore[no-any-return]

    if not examples:
        return
    first = next(iter(examples))
    if (b := body("/api/plan", "post")) is not None:
        b["examples"] = {
            **examples,
            "library_reference": {
                "summary": "a stored scenario with overrides (setting 2: pedestrians 200)",
                "value": {"scenario_id": f"builtin-{first}", "severity_table": "setting_2", "epsilon": 0.01},
            },
        }
    if (b := body("/api/scenarios", "post")) is not None:
        b["examples"] = examples
    if (b := body("/api/scenarios/{scenario_id}", "put")) is not None:
        b["examples"] = {k: {"summary": v["summary"], "value": {"scenario": v["value"], "base_revision": 1}}
                         for k, v in examples.items()}
    if (b := body("/api/severity-map", "post")) is not None:
        b["examples"] = {
            k: {"summary": f"{v['summary']}, t = 0.5 s, 0.5 m grid",
                "value": {"scenario": v["value"], "t": 0.5,
                          "grid": {"x": [-10.0, 60.0], "y": [-12.0, 12.0], "resolution": 0.5}}}
            for k, v in examples.items()
        }


def _apply_limits(schema: dict[str, Any], settings: Settings) -> None:
    """The service limits in the published schema: a client generated from it sends what is planned."""
    lim = settings.limits
    comps = schema.get("components", {}).get("schemas", {})
    if (obstacles := comps.get("Scenario", {}).get("properties", {}).get("obstacles")) is not None:
        obstacles["maxItems"] = min(obstacles.get("maxItems", lim.max_obstacles), lim.max_obstacles)
        obstacles["description"] = f"at most {lim.max_obstacles} (service limit CSPLAN_LIMITS__MAX_OBSTACLES)"
    for name in ("Horizon", "HorizonOverride"):
        props = comps.get(name, {}).get("properties", {})
        for field, top in (("steps", lim.max_steps), ("duration", lim.max_duration_s)):
            if field not in props:
                continue
            target = props[field]
            for alt in target.get("anyOf", [target]):
                if alt.get("type") in ("integer", "number"):
                    alt["maximum"] = min(alt.get("maximum", top), top)


def _document_body_errors(schema: dict[str, Any]) -> None:
    """Every operation with a JSON body can answer 400 (unreadable body), 413 (too large) and 415 (not JSON,
    see :data:`app.errors.HANDLERS`): say so in each, routers of other areas included."""
    error = {"$ref": "#/components/schemas/ErrorOut"}
    if "ErrorOut" not in schema.get("components", {}).get("schemas", {}):
        return
    for item in schema.get("paths", {}).values():
        for op in item.values():
            content = op.get("requestBody", {}).get("content", {}) if isinstance(op, dict) else {}
            if "application/json" not in content:
                continue
            responses = op.setdefault("responses", {})
            for code, what in BODY_ERRORS.items():
                if code in (400, 413, 415) and str(code) not in responses:
                    responses[str(code)] = {"description": what["description"],
                                            "content": {"application/json": {"schema": error}}}


def _document_security(schema: dict[str, Any], settings: Settings) -> None:
    """Library writes need the bearer token only when the server sets one (``CSPLAN_API_TOKEN``):
    without it the schema declares no security, as the server asks for none."""
    if token_required(settings):
        return
    for item in schema.get("paths", {}).values():
        for op in item.values():
            if isinstance(op, dict):
                op.pop("security", None)
                for code in ("401",):
                    op.get("responses", {}).pop(code, None)
    schema.get("components", {}).pop("securitySchemes", None)


def install_openapi(app: FastAPI, settings: Settings) -> None:
    """``app.openapi()`` answers FastAPI's schema with the additions above, built once on first use."""
    examples = _examples(settings)
    base_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = base_openapi()
            _apply_limits(schema, settings)
            _document_body_errors(schema)
            _document_security(schema, settings)
            _add_examples(schema, examples)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
