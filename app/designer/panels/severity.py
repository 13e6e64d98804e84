"""The Severity tab: C per kind (Table 1) and its presets, ε, horizon, footprint, layer switches."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from app.designer import limits as lim
from app.designer.panels.base import Panel, set_value
from planner.model.presets import PRESET_DESCRIPTIONS, SEVERITY_PRESETS, ObstacleKind
from planner.model.scenario import PRINCIPLES

PRINCIPLE_WORDS = {"total": "Everyone's harm counts (total)", "worst_off": "Spare the one hurt most (worst-off)"}
"""The principle selector's words per ``Scenario.principle``."""
PRINCIPLE_LINES = {
    "total": "The car keeps the **sum** of everyone's harm as small as it can (the paper's J1), "
             "even when that puts most of it on one person.",
    "worst_off": "The car keeps the harm of the **one person or object hurt most** as small as it can: "
                 "it spreads the harm rather than let one take it all (the sum only breaks ties).",
}
"""One line explaining each principle, under the selector (one per ``PRINCIPLES``)."""


EPSILON_STEP = 1e-6
"""The ε field's step: also its precision on screen (1e-4 would read 0.000 at a step of 0.005)."""


def epsilon_words(epsilon: float) -> str:
    """ε in scientific notation and as a share: what level 2 may give up of J1* to steer less."""
    return f"<small>ε = {epsilon:.1e}: the chosen path may have up to {epsilon:.2%} more J1 than J1*.</small>"


class SeverityPanel(Panel):
    tab = "Severity"

    def build(self, gui: Any) -> None:
        ctx = self.ctx
        gui.add_markdown("Severity value **C** per kind of object (Table 1 of the paper): how bad it is to "
                         "hit one. Higher = the planner tries harder to avoid it.")
        self.principle = gui.add_dropdown("Whose harm counts", tuple(PRINCIPLE_WORDS[p] for p in PRINCIPLES),
                                          hint="What the least-severity path minimises (Scenario.principle)")
        self.principle_line = gui.add_markdown(PRINCIPLE_LINES["total"])
        for name in SEVERITY_PRESETS:
            b = gui.add_button(f"Preset: {name.replace('_', ' ')}", hint=PRESET_DESCRIPTIONS.get(name))
            b.on_click(self._preset_cb(name))
        self.sev: dict[str, Any] = {}
        lo, hi = lim.SEVERITY_VALUE.widget(1.0)
        for k in ObstacleKind:
            h = gui.add_number(f"C {k.value}", 0.0, min=lo, max=hi, step=1.0)
            h.on_update(self._severity_cb(k.value, h))
            self.sev[k.value] = h
        lo, hi = lim.EPSILON.widget(EPSILON_STEP)
        self.eps = gui.add_number("ε (level-2 slack)", 0.01, min=lo, max=hi, step=EPSILON_STEP,
                                  hint="Level 2 may raise J1 by at most ε·J1* to steer less (eq. 16)")
        self.eps_line = gui.add_markdown(" ")
        lo, hi = lim.HORIZON_DURATION.widget(0.1)
        self.duration = gui.add_number("Horizon [s]", 3.0, min=lo, max=hi, step=0.1)
        lo, hi = lim.HORIZON_STEPS.widget(1.0)
        self.steps = gui.add_number("Steps N", 30, min=int(lo), max=int(hi), step=1)
        self.footprint = gui.add_dropdown("Ego footprint", ("discs", "point"),
                                          hint="point: the paper's rear-axle point; discs: the body")
        self.heat = gui.add_checkbox("Show heat-map", True)
        self.candidates = gui.add_checkbox("Show other multi-start paths", True)

        def edit(fn: Callable[[], Any], what: str) -> Callable[[Any], None]:
            def cb(_e: Any) -> None:
                if not ctx.quiet.active:
                    ctx.after_edit(fn(), what)

            return cb

        self.eps.on_update(edit(lambda: ctx.session.set_epsilon(float(self.eps.value)), "ε"))
        self.duration.on_update(edit(lambda: ctx.session.set_horizon(duration=float(self.duration.value)),
                                     "horizon"))
        self.steps.on_update(edit(lambda: ctx.session.set_horizon(steps=int(self.steps.value)), "steps"))
        self.footprint.on_update(edit(lambda: ctx.session.set_footprint(str(self.footprint.value)), "footprint"))
        self.principle.on_update(edit(lambda: ctx.session.set_principle(self.chosen_principle()), "whose harm counts"))
        self.heat.on_update(lambda _e: ctx.mark("time"))
        self.candidates.on_update(lambda _e: ctx.mark("plan"))
        if ctx.session.fixed is not None:  # a room's scenario: the room plans with its own ε and horizon
            for h in (self.eps, self.duration, self.steps, self.footprint, self.principle):
                h.disabled = True

    def chosen_principle(self) -> str:
        """The ``Scenario.principle`` the selector shows."""
        words = str(self.principle.value)
        return next((p for p, w in PRINCIPLE_WORDS.items() if w == words), words)

    def _preset_cb(self, name: str) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            self.ctx.after_edit(self.ctx.session.apply_preset(name), f"preset {name}")

        return cb

    def _severity_cb(self, kind: str, h: Any) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            if not self.ctx.quiet.active:
                self.ctx.after_edit(self.ctx.session.set_severity(kind, float(h.value)), f"C {kind}")

        return cb

    def render(self, dirty: set[str]) -> None:
        if "scenario" not in dirty:
            return
        scenario = self.ctx.session.scenario
        with self.ctx.quiet():
            for kind, h in self.sev.items():
                set_value(h, float(scenario.severity_table[ObstacleKind(kind)]))
            set_value(self.eps, scenario.epsilon)
            self.eps_line.content = epsilon_words(scenario.epsilon)
            set_value(self.duration, scenario.horizon.duration)
            set_value(self.steps, scenario.horizon.steps)
            set_value(self.footprint, scenario.ego.footprint)
            set_value(self.principle, PRINCIPLE_WORDS[scenario.principle])
        self.principle_line.content = PRINCIPLE_LINES[scenario.principle]
