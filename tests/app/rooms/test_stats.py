"""What a room's submissions say together (app/rooms/stats.py): distributions, the group's
weights, the manoeuvre classes, the shift between rounds and the rule-9 prompt."""

from __future__ import annotations

import statistics
from collections.abc import Mapping

import pytest

from app.rooms import stats
from app.rooms.stats import Entry

KINDS = ("pedestrian", "bicycle", "car")
OBSTACLES = {"adult": "pedestrian", "child": "pedestrian", "cyclist": "bicycle", "parked_car": "car"}


def entry(pid: str, table: Mapping[str, float], overrides: Mapping[str, float] | None = None,
          manoeuvre: str = "left of parked_car", j1: float = 1.0) -> Entry:
    """A participant's entry: each obstacle's C is its override, else its kind's."""
    overrides = overrides or {}
    constants = {oid: float(overrides.get(oid, table[kind])) for oid, kind in OBSTACLES.items()}
    return Entry(pid, f"name {pid}", dict(table), constants, manoeuvre, j1)


def table(pedestrian: float, bicycle: float = 40.0, car: float = 20.0) -> dict[str, float]:
    return {"pedestrian": pedestrian, "bicycle": bicycle, "car": car}


# ------------------------------------------------------------------ distributions


def test_distribution_has_median_linear_quartiles_min_max_and_n() -> None:
    values = [70.0, 10.0, 40.0, 20.0]
    q1, med, q3 = statistics.quantiles(values, n=4, method="inclusive")
    d = stats.distribution(values)
    assert d == {"n": 4, "median": pytest.approx(med), "q1": pytest.approx(q1), "q3": pytest.approx(q3),
                 "min": 10.0, "max": 70.0}
    assert (d["q1"], d["median"], d["q3"]) == pytest.approx((17.5, 30.0, 47.5))


def test_distribution_of_one_value_and_of_none() -> None:
    assert stats.distribution([5.0]) == {"n": 1, "median": 5.0, "q1": 5.0, "q3": 5.0, "min": 5.0, "max": 5.0}
    assert stats.distribution([]) == {"n": 0, "median": None, "q1": None, "q3": None, "min": None, "max": None}


def test_per_kind_counts_only_entries_that_weigh_the_kind() -> None:
    entries = [entry("a", table(10)), entry("b", table(30)), entry("c", table(50))]
    partial = Entry("d", "d", {"pedestrian": 90.0}, {}, "m", 0.0)
    got = stats.per_kind([*entries, partial], ["pedestrian", "car"])
    assert got["pedestrian"]["n"] == 4 and got["pedestrian"]["max"] == 90.0
    assert got["pedestrian"]["median"] == pytest.approx(40.0)
    assert got["car"] == stats.distribution([20.0, 20.0, 20.0])


# ------------------------------------------------------------------ the group's weights


def test_group_table_is_each_kinds_median() -> None:
    entries = [entry("a", table(10, car=5)), entry("b", table(200, car=15)), entry("c", table(40, car=100))]
    group, overrides = stats.group_weights(entries, KINDS, OBSTACLES)
    assert group == {"pedestrian": 40.0, "bicycle": 40.0, "car": 15.0}
    assert overrides == {}


def test_a_child_override_enters_the_group_only_where_its_median_differs_from_the_kinds() -> None:
    # two of three weigh the child above the adults: the child's median (100) is not the pedestrians' (40)
    entries = [entry("a", table(40), {"child": 200}), entry("b", table(40), {"child": 100}), entry("c", table(40))]
    group, overrides = stats.group_weights(entries, KINDS, OBSTACLES)
    assert group["pedestrian"] == 40.0
    assert overrides == {"child": 100.0}
    # one of three: the child's median is the pedestrians' median, so no override
    lone = [entry("a", table(40), {"child": 200}), entry("b", table(40)), entry("c", table(40))]
    assert stats.group_weights(lone, KINDS, OBSTACLES)[1] == {}


def test_an_override_equal_to_the_kinds_median_is_not_an_override() -> None:
    # everyone sets the child to their own pedestrian value: nothing to single out
    entries = [entry(p, table(v), {"child": v}) for p, v in (("a", 10.0), ("b", 30.0), ("c", 90.0))]
    assert stats.group_weights(entries, KINDS, OBSTACLES)[1] == {}


def test_an_override_below_the_kind_enters_too() -> None:
    entries = [entry("a", table(80), {"cyclist": 5}), entry("b", table(80), {"cyclist": 10})]
    group, overrides = stats.group_weights(entries, KINDS, OBSTACLES)
    assert group["bicycle"] == 40.0 and overrides == {"cyclist": 7.5}


# ------------------------------------------------------------------ classes and the majority


def test_classes_are_counted_most_chosen_first_with_shares() -> None:
    entries = [entry("a", table(1), manoeuvre="right"), entry("b", table(1), manoeuvre="left"),
               entry("c", table(1), manoeuvre="left"), entry("d", table(1), manoeuvre="braking")]
    ranked = stats.classes(entries)
    assert ranked == [{"manoeuvre": "left", "count": 2, "share": 0.5},
                      {"manoeuvre": "braking", "count": 1, "share": 0.25},
                      {"manoeuvre": "right", "count": 1, "share": 0.25}]
    assert stats.majority(ranked) == "left"


def test_a_tie_for_the_majority_goes_to_the_first_name() -> None:
    entries = [entry("a", table(1), manoeuvre="right of car"), entry("b", table(1), manoeuvre="left of car"),
               entry("c", table(1), manoeuvre="right of car"), entry("d", table(1), manoeuvre="left of car")]
    ranked = stats.classes(entries)
    assert [c["manoeuvre"] for c in ranked] == ["left of car", "right of car"]
    assert stats.majority(ranked) == "left of car"
    assert sum(c["share"] for c in ranked) == pytest.approx(1.0)


def test_no_entries_no_classes_no_majority() -> None:
    assert stats.classes([]) == []
    assert stats.majority([]) is None


# ------------------------------------------------------------------ shift between rounds


def test_shift_has_each_persons_change_and_each_kinds_change_of_spread() -> None:
    before = [entry("a", table(10)), entry("b", table(40)), entry("c", table(100)), entry("gone", table(400))]
    after = [entry("a", table(30)), entry("b", table(40, car=25)), entry("c", table(50)), entry("new", table(45))]
    got = stats.shift(after, before, KINDS)
    assert [p["participant_id"] for p in got["participants"]] == ["a", "b", "c"]  # in both rounds only
    changes = {p["participant_id"]: p["changes"] for p in got["participants"]}
    assert changes["a"] == {"pedestrian": 20.0, "bicycle": 0.0, "car": 0.0}
    assert changes["b"] == {"pedestrian": 0.0, "bicycle": 0.0, "car": 5.0}
    assert changes["c"]["pedestrian"] == -50.0

    def iqr(values: list[float]) -> float:
        q1, _, q3 = statistics.quantiles(values, n=4, method="inclusive")
        return q3 - q1

    ped = got["spread"]["pedestrian"]
    assert ped["previous"] == pytest.approx(iqr([10, 40, 100, 400]))
    assert ped["current"] == pytest.approx(iqr([30, 40, 50, 45]))
    assert ped["change"] == pytest.approx(ped["current"] - ped["previous"])
    assert ped["change"] < 0  # the room came closer together
    assert got["spread"]["bicycle"] == {"previous": 0.0, "current": 0.0, "change": 0.0}


def test_shift_without_a_previous_round_has_no_spread_change() -> None:
    got = stats.shift([entry("a", table(30))], [], KINDS)
    assert got["participants"] == []
    assert got["spread"]["pedestrian"] == {"previous": None, "current": 0.0, "change": None}


# ------------------------------------------------------------------ rule 9


def test_rule_9_names_who_weighs_a_child_apart_from_an_adult() -> None:
    entries = [entry("a", table(40), {"child": 200}), entry("b", table(40)), entry("c", table(80), {"adult": 60})]
    note = stats.rule_9(entries, OBSTACLES)
    assert note is not None
    assert note["count"] == 2
    assert [p["participant_id"] for p in note["participants"]] == ["a", "c"]
    assert note["participants"][0]["weights"] == {"pedestrian": {"adult": 40.0, "child": 200.0}}
    assert note["participants"][1]["weights"] == {"pedestrian": {"adult": 60.0, "child": 80.0}}
    assert note["note"].startswith("2 of 3 weight tables")
    assert stats.RULE_9 in note["note"]
    assert "German Ethics Commission" in stats.RULE_9 and "age" in stats.RULE_9


def test_no_rule_9_note_when_everyone_weighs_all_pedestrians_alike() -> None:
    # people differ from each other and pedestrians from cyclists and cars: no personal distinction
    entries = [entry("a", table(10, bicycle=90, car=500)), entry("b", table(400, bicycle=1)),
               entry("c", table(40), {"child": 40, "adult": 40})]
    assert stats.rule_9(entries, OBSTACLES) is None
    assert stats.rule_9([], OBSTACLES) is None


def test_rule_9_is_about_people_not_objects() -> None:
    obstacles = {**OBSTACLES, "other_car": "car"}
    e = Entry("a", "a", table(40), {"adult": 40.0, "child": 40.0, "cyclist": 40.0, "parked_car": 20.0,
                                    "other_car": 90.0}, "m", 0.0)
    assert stats.personal_distinctions(e, obstacles) == {}
    assert stats.rule_9([e], obstacles) is None
    two_cyclists = {"cyclist": "bicycle", "cyclist_2": "bicycle"}
    c = Entry("b", "b", table(40), {"cyclist": 40.0, "cyclist_2": 10.0}, "m", 0.0)
    assert stats.personal_distinctions(c, two_cyclists) == {"bicycle": {"cyclist": 40.0, "cyclist_2": 10.0}}


# ------------------------------------------------------------------ stated and revealed


def test_stated_constants_take_a_kinds_table_value_and_an_obstacles_own() -> None:
    e = entry("a", table(60.0, car=15.0), {"child": 300.0})
    assert stats.stated_constants(e, ["pedestrian", "car", "child"]) == {"pedestrian": 60.0, "car": 15.0,
                                                                        "child": 300.0}
    assert stats.ratios_to({"pedestrian": 60.0, "car": 15.0}, "pedestrian") == {"pedestrian": 1.0, "car": 0.25}
    assert stats.ratios_to({"pedestrian": 0.0, "car": 15.0}, "pedestrian") == {"pedestrian": None, "car": None}


def revealed_of(car_constant: float, car_ratio: float) -> dict[str, object]:
    return {"estimate": {"pedestrian": {"ratio": 1.0, "low": 1.0, "high": 1.0, "constant": 40.0},
                         "car": {"ratio": car_ratio, "low": car_ratio / 2, "high": car_ratio * 2,
                                 "constant": car_constant}}}


def test_stated_and_revealed_distributions_count_each_side_apart() -> None:
    people = [
        {"stated": {"constants": {"pedestrian": 40.0, "car": 20.0}, "ratios": {"pedestrian": 1.0, "car": 0.5}},
         "revealed": revealed_of(4.0, 0.1)},
        {"stated": {"constants": {"pedestrian": 0.0, "car": 10.0}, "ratios": {"pedestrian": None, "car": None}},
         "revealed": None},
        {"stated": None, "revealed": revealed_of(12.0, 0.3)},
    ]
    got = stats.stated_and_revealed(people, ["pedestrian", "car"])
    car = got["car"]
    assert (car["stated"]["n"], car["stated"]["min"], car["stated"]["max"]) == (2, 10.0, 20.0)
    assert (car["revealed"]["n"], car["revealed"]["median"]) == (2, 8.0)
    assert (car["stated_ratio"]["n"], car["stated_ratio"]["median"]) == (1, 0.5)  # a ratio to C = 0 is left out
    assert car["revealed_ratio"]["median"] == pytest.approx(0.2)
    assert got["pedestrian"]["revealed"]["median"] == 40.0
    assert stats.stated_and_revealed([], ["car"])["car"]["revealed"]["n"] == 0
