"""One router per area: planning, severity, scenario library, meta (health, version)."""
