"""The Results tab's numbers in words: durations in seconds, counts as counts, J1 with its unit."""

from __future__ import annotations

import viser

from app.designer.panels.results import J1_UNIT, ResultsPanel, timing_line

from .test_user_text import harness, hostile_scenario


def test_the_timing_line_gives_seconds_for_durations_and_counts_for_counts() -> None:
    line = timing_line({"total_s": 0.123, "level1_s": 0.1, "global_stage_reused_paths": 3145.0}, 0.25)
    assert "solve 0.12 s" in line and "level1 0.10 s" in line
    assert "global stage reused paths 3145" in line and "3145.00 s" not in line
    assert line.endswith("edit → result 0.25 s")
    assert "edit" not in timing_line({"total_s": 0.1}, None)


def test_the_results_tab_gives_j1_its_unit(server: viser.ViserServer) -> None:
    h, _client = harness(server, hostile_scenario())
    results: ResultsPanel = h.add(ResultsPanel(h.ctx))
    try:
        h.show_plan()
        assert f"= 1 {J1_UNIT} (" in results.status.content  # J1* of the fake plan, with its unit
    finally:
        h.close()


def test_the_expert_switch_shows_timings_and_j2_which_are_off_by_default(server: viser.ViserServer) -> None:
    from app.designer.panels.base import set_value

    h, _client = harness(server, hostile_scenario())
    results: ResultsPanel = h.add(ResultsPanel(h.ctx))
    try:
        h.show_plan()
        assert not results.expert.value and not h.ctx.expert
        plain = results.status.content
        assert "**Timing:**" not in plain and "**J2**" not in plain and "stale results dropped" not in plain
        set_value(results.expert, True)
        h.render()
        expert = results.status.content
        assert h.ctx.expert and "**Timing:**" in expert and "**J2**" in expert and "ε = 1.0e-02" in expert
    finally:
        h.close()


def test_epsilon_is_written_in_scientific_notation() -> None:
    from app.designer.panels.severity import EPSILON_STEP, epsilon_words

    assert "ε = 1.0e-04" in epsilon_words(1e-4) and "0.01%" in epsilon_words(1e-4)
    assert EPSILON_STEP <= 1e-4 / 10  # the field's own digits show 1e-4 too
