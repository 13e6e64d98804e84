"""The obstacle editor (Scene tab): the selected obstacle's kind, shape, size, motion and own C."""

from __future__ import annotations

import math
from typing import Any

from app.designer import limits as lim
from app.designer.model import UNCERTAINTY_FIELDS
from app.designer.panels.base import Panel, set_value
from app.designer.text import md_text
from planner import Obstacle
from planner.model.presets import ObstacleKind
from planner.model.scenario import KIND_DEFAULTS


class ObstacleEditorPanel(Panel):
    tab = "Scene"

    def build(self, gui: Any) -> None:
        self.hint = gui.add_markdown("Click an obstacle (or pick it below) to edit it.")
        with gui.add_folder("Obstacle editor"):
            self.select = gui.add_dropdown("Obstacle", ("(none)",))
            self.label = gui.add_text("Label", "", hint="a name for people, shown in the scene and the tables "
                                      "(child, father with pram); empty: the id")
            self.set_label = gui.add_button("Set label")  # (the field sends every keystroke)
            self.kind = gui.add_dropdown("Kind", tuple(k.value for k in ObstacleKind))
            self.shape = gui.add_dropdown("Shape", ("circle", "ellipse", "rectangle"))
            lo, hi = lim.COORDINATE.widget(0.1)
            self.x = gui.add_number("x [m]", 0.0, min=lo, max=hi, step=0.1,
                                    hint="its centre at t = 0 (type a value to move it without a mouse)")
            self.y = gui.add_number("y [m]", 0.0, min=lo, max=hi, step=0.1, hint="its centre at t = 0")
            self.length = self._number(gui, "Length [m]", lim.OBSTACLE_LENGTH, 0.05)
            self.width = self._number(gui, "Width [m]", lim.OBSTACLE_WIDTH, 0.05)
            self.speed = self._number(gui, "Speed [m/s]", lim.OBSTACLE_SPEED, 0.1)
            lo, hi = lim.OBSTACLE_HEADING.widget(1.0, scale=180.0 / math.pi)
            self.heading = gui.add_number("Heading [°]", 0.0, min=max(lo, -360.0), max=min(hi, 360.0), step=1.0)
            self.fuzz = self._number(gui, "Fuzziness d", lim.OBSTACLE_FUZZINESS, 0.05,
                                     hint="d of eq. (1): how soft the obstacle's edge is")
            self.own = gui.add_checkbox("Own severity value", False, hint="e.g. a child rated 200 among adults at 40")
            self.own_value = self._number(gui, "Own C", lim.OBSTACLE_SEVERITY, 1.0)
            self.uncertainty = self._uncertainty_fields(gui)
            self.delete = gui.add_button("Delete this obstacle", color="red")
        ctx = self.ctx

        def on_select(_e: Any) -> None:
            if not ctx.quiet.active and self.select.value in {o.id for o in ctx.session.scenario.obstacles}:
                ctx.select(str(self.select.value))
        self.select.on_update(on_select)

        self.set_label.on_click(lambda _e: self.apply_label())
        self.kind.on_update(lambda _e: self._edit_kind())
        self.shape.on_update(lambda _e: self._edit_shape())
        for h, name in ((self.length, "length"), (self.width, "width"), (self.speed, "speed"),
                        (self.fuzz, "fuzziness")):
            h.on_update(self._field_cb(name, h))
        self.heading.on_update(lambda _e: self._edit(heading=math.radians(float(self.heading.value))))
        self.x.on_update(lambda _e: self._edit_position(0, float(self.x.value)))
        self.y.on_update(lambda _e: self._edit_position(1, float(self.y.value)))
        for path, h in self.uncertainty.items():
            h.on_update(self._uncertainty_cb(path, h))

        def on_own(_e: Any) -> None:
            if ctx.quiet.active:
                return
            self.own_value.disabled = not self.own.value
            self._edit(severity=float(self.own_value.value) if self.own.value else None)
        self.own.on_update(on_own)

        def on_own_value(_e: Any) -> None:
            if self.own.value:
                self._edit(severity=float(self.own_value.value))
        self.own_value.on_update(on_own_value)

        def on_delete(_e: Any) -> None:
            if ctx.selected is not None:
                oid = ctx.selected
                ctx.after_edit(ctx.session.delete_obstacle(oid), f"deleted {oid}")
        self.delete.on_click(on_delete)
        if ctx.session.fixed is not None:  # a room's scenario: only the own C stays editable
            for h in (self.label, self.set_label, self.kind, self.shape, self.x, self.y, self.length, self.width,
                      self.speed, self.heading, self.fuzz, self.delete, *self.uncertainty.values()):
                h.disabled = True

    @staticmethod
    def _number(gui: Any, label: str, limits: lim.Limits, step: float, hint: str | None = None) -> Any:
        lo, hi = limits.widget(step)
        return gui.add_number(label, max(lo, step), min=lo, max=hi, step=step, hint=hint)

    @staticmethod
    def _uncertainty_fields(gui: Any) -> dict[str, Any]:
        """The four numbers of the obstacle's position uncertainty, by ``UNCERTAINTY_FIELDS`` path."""
        lo, hi = lim.UNCERTAINTY_SIGMA.widget(0.05)
        out: dict[str, Any] = {}
        with gui.add_folder("Position uncertainty (0 = certain)", expand_by_default=False):
            gui.add_markdown("<small>How far off the obstacle's position may be, as a standard deviation "
                             "along and across its heading at t = 0, growing per second of the horizon. "
                             "The rings in the scene show 1 σ and 2 σ of its centre.</small>")
            for path, label in UNCERTAINTY_FIELDS.items():
                hint = "[m] at t = 0" if path.startswith("sigma") else "[m/s]: how fast the error grows"
                out[path] = gui.add_number(label, 0.0, min=lo, max=hi, step=0.05, hint=hint)
        return out

    def _uncertainty_cb(self, part: str, h: Any) -> Any:
        def cb(_e: Any) -> None:
            ctx = self.ctx
            if ctx.quiet.active or ctx.selected is None:
                return
            out = ctx.session.set_uncertainty(ctx.selected, part, float(h.value))
            ctx.after_edit(out, f"{ctx.selected}: {UNCERTAINTY_FIELDS[part]}")

        return cb

    def apply_label(self) -> None:
        """The label typed into the field, as one edit (empty: none, the id again)."""
        self._edit(label=str(self.label.value).strip() or None)

    def _field_cb(self, name: str, h: Any) -> Any:
        def cb(_e: Any) -> None:
            self._edit(**{name: float(h.value)})

        return cb

    def _edit(self, **values: Any) -> None:
        ctx = self.ctx
        if ctx.quiet.active or ctx.selected is None:
            return
        ctx.after_edit(ctx.session.set_obstacle(ctx.selected, **values), f"{ctx.selected}: {', '.join(values)}")

    def _edit_position(self, axis: int, value: float) -> None:
        """The typed coordinate as a move; the other stays as it is (the fields round it)."""
        if self.ctx.quiet.active or self.ctx.selected is None:
            return
        position = list(self.ctx.session.scenario.obstacle(self.ctx.selected).position)
        position[axis] = value
        self._edit(position=tuple(position))

    def _edit_kind(self) -> None:
        if self.ctx.quiet.active or self.ctx.selected is None:
            return
        kind = ObstacleKind(str(self.kind.value))
        shape, length, width = KIND_DEFAULTS[kind]
        self._edit(kind=kind.value, shape=shape, length=length, width=length if shape == "circle" else width)

    def _edit_shape(self) -> None:
        if self.ctx.quiet.active or self.ctx.selected is None:
            return
        o = self.ctx.session.scenario.obstacle(self.ctx.selected)
        shape = str(self.shape.value)
        self._edit(shape=shape, width=o.length if shape == "circle" else o.width)

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"scenario", "selection"}:
            return
        ctx = self.ctx
        scenario = ctx.session.scenario
        ids = [o.id for o in scenario.obstacles]
        if ctx.selected not in ids:
            ctx.selected = ids[0] if ids else None
        with ctx.quiet():
            if "scenario" in dirty:
                self.select.options = tuple(ids) or ("(none)",)
            if ctx.selected is not None:
                set_value(self.select, ctx.selected)
                self._fill(scenario.obstacle(ctx.selected))
        if "selection" in dirty and ctx.selected is not None:
            o = scenario.obstacle(ctx.selected)
            named = f" ({md_text(o.id)})" if o.label else ""
            self.hint.content = f"Selected **{md_text(o.display_name)}**{named}"

    def _fill(self, o: Obstacle) -> None:
        set_value(self.label, o.label or "")
        set_value(self.kind, o.kind.value)
        set_value(self.shape, o.shape)
        set_value(self.x, round(o.position[0], 2))
        set_value(self.y, round(o.position[1], 2))
        set_value(self.length, o.length)
        set_value(self.width, o.width)
        set_value(self.speed, o.speed)
        set_value(self.heading, round(math.degrees(o.heading), 1))
        set_value(self.fuzz, o.fuzziness)
        set_value(self.own, o.severity is not None)
        table = self.ctx.session.scenario.severity_table
        set_value(self.own_value, o.severity if o.severity is not None else table[o.kind])
        self.own_value.disabled = o.severity is None
        self.speed.disabled = o.trajectory is not None or self.ctx.session.fixed is not None
        u = o.uncertainty
        values = {"sigma.0": 0.0, "sigma.1": 0.0, "growth.0": 0.0, "growth.1": 0.0} if u is None else {
            "sigma.0": u.sigma[0], "sigma.1": u.sigma[1], "growth.0": u.growth[0], "growth.1": u.growth[1]}
        for path, h in self.uncertainty.items():
            set_value(h, float(values[path]))
