"""Token and key guesses: a few are free, then each wrong guess from one address makes it wait
twice as long (429 + Retry-After), the right token included; other addresses are not held up.
And the security headers of every answer."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from app.security import FREE_GUESSES, GuessLimiter, TooManyGuesses
from tests.app.api.conftest import Client, make_settings, street

TOKEN = "workshop-secret"


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_the_waits_double_after_the_free_guesses_and_a_right_guess_clears_them() -> None:
    clock = Clock()
    limiter = GuessLimiter(free=3, first_wait_s=1.0, longest_wait_s=8.0, clock=clock)
    assert [limiter.failed("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    waits = []
    for _ in range(5):
        waits.append(limiter.failed("a"))
        with pytest.raises(TooManyGuesses) as err:
            limiter.check("a")
        assert err.value.retry_after_s == int(waits[-1]) and "try again in" in str(err.value)
        clock.now += waits[-1]  # waited it out
        limiter.check("a")
    assert waits == [1.0, 2.0, 4.0, 8.0, 8.0]  # doubling, up to the longest wait
    limiter.check("b")  # another address is not held up
    assert limiter.guess("a", right=True)
    assert limiter.failed("a") == 0.0  # starts afresh


def test_a_locked_client_is_refused_unchecked_and_forgotten_when_idle() -> None:
    clock = Clock()
    limiter = GuessLimiter(free=0, first_wait_s=5.0, forget_after_s=60.0, clock=clock)
    assert not limiter.guess("a", right=False)
    with pytest.raises(TooManyGuesses):
        limiter.guess("a", right=True)  # the right token too: guessing cannot outpace the waits
    clock.now += 61.0
    assert limiter.failed("a") == 5.0  # forgotten: the count restarted


def test_a_flood_of_addresses_cannot_grow_the_memory() -> None:
    limiter = GuessLimiter(max_clients=100)
    for i in range(10_000):
        limiter.failed(f"10.0.{i // 256}.{i % 256}")
    assert len(limiter._records) == 100


def _client_from(c: Client, address: str) -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=c.app, client=(address, 40000)),
                             base_url="http://csplan.test")


@pytest.mark.anyio
async def test_repeated_wrong_tokens_get_429_with_a_growing_wait(tmp_path: Path) -> None:
    clock = Clock()
    client = Client(make_settings(tmp_path, api_token=TOKEN))
    async with client as c:
        client.app.state.guesses = GuessLimiter(clock=clock)
        bad, good = {"Authorization": "Bearer guess"}, {"Authorization": f"Bearer {TOKEN}"}
        async with _client_from(client, "10.0.0.66") as hostile, _client_from(client, "10.0.0.2") as other:
            for _ in range(FREE_GUESSES + 1):
                assert (await hostile.post("/api/scenarios", json=street(), headers=bad)).status_code == 403
            locked = await hostile.post("/api/scenarios", json=street(), headers=bad)
            assert locked.status_code == 429 and locked.headers["retry-after"] == "1"
            assert "too many wrong tokens" in locked.json()["detail"]
            assert (await hostile.post("/api/scenarios", json=street(), headers=good)).status_code == 429
            assert (await other.post("/api/scenarios", json=street(), headers=good)).status_code == 201
            clock.now += 1.0
            assert (await hostile.post("/api/scenarios", json=street(), headers=bad)).status_code == 403
            again = await hostile.post("/api/scenarios", json=street(), headers=bad)
            assert again.status_code == 429 and again.headers["retry-after"] == "2"  # it grew
            sweep = await hostile.post("/api/sweeps", headers=bad, json={
                "scenario": street(), "axes": [{"path": "epsilon", "values": [0.1]}]})
            assert sweep.status_code == 429  # one count for every guarded route
            clock.now += 2.0
            assert (await hostile.post("/api/scenarios", json=street(), headers=good)).status_code == 201
        schema = (await c.get("/api/openapi.json")).json()
        assert "429" in schema["paths"]["/api/scenarios"]["post"]["responses"]


@pytest.mark.anyio
async def test_every_answer_carries_the_security_headers(tmp_path: Path) -> None:
    async with Client(make_settings(tmp_path)) as c:
        for r in (await c.get("/api/health"), await c.get("/docs"), await c.get("/api/nope"),
                  await c.post("/api/scenarios", content=b"{", headers={"Content-Type": "application/json"})):
            assert r.headers["x-content-type-options"] == "nosniff", r.url
            assert r.headers["x-frame-options"] == "DENY" and r.headers["referrer-policy"] == "no-referrer"
