"""One router per area: planning, severity, CommonRoad, scenario library, sweeps, meta (health, version),
and the two pages outside the schema (``/docs``, ``/``)."""
