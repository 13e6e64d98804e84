"""The log's key filter (app/logging_filters.py): key and token values in query strings are redacted."""

from __future__ import annotations

import logging

from app.logging_filters import REDACTED, RedactKeys, redact, uvicorn_log_config


def test_key_and_token_values_are_redacted_and_the_rest_kept() -> None:
    assert redact("GET /api/rooms/AB2CDE/report.csv?key=s3cr3t-_x HTTP/1.1") == (
        f"GET /api/rooms/AB2CDE/report.csv?key={REDACTED} HTTP/1.1")
    assert redact("/?room=AB2CDE&key=abc&x=1") == f"/?room=AB2CDE&key={REDACTED}&x=1"
    assert redact("/x?facilitator_key=a&participant_key=b&access_token=c&round=2") == (
        f"/x?facilitator_key={REDACTED}&participant_key={REDACTED}&access_token={REDACTED}&round=2")
    assert redact("/x?KEY=a&k%65y=b&ke+y=c") == f"/x?KEY={REDACTED}&k%65y={REDACTED}&ke+y=c"
    assert redact("/api/rooms/AB2CDE/results?round=2") == "/api/rooms/AB2CDE/results?round=2"
    assert redact("monkey business, no query") == "monkey business, no query"


def test_the_filter_keeps_the_shape_of_the_access_logs_arguments() -> None:
    record = logging.LogRecord("uvicorn.access", logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                               ("127.0.0.1:5", "GET", "/r.csv?key=s3cr3t", "1.1", 200), None)
    assert RedactKeys().filter(record)
    assert record.args == ("127.0.0.1:5", "GET", f"/r.csv?key={REDACTED}", "1.1", 200)
    assert "s3cr3t" not in record.getMessage()
    config = uvicorn_log_config()
    assert all("redact_keys" in h["filters"] for h in config["handlers"].values())
