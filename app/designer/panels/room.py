"""The panels of a workshop room: the room line above the tabs, the Room tab (a participant's name
and status, or the facilitator's phases, rounds and links), the Severity tab's Submit, the reveal
(:mod:`app.designer.reveal`), and the Library tab's "Start a room from this scenario".

The seat (:class:`app.designer.room_seat.RoomSeat`) does the work; these panels show what it says.
Callbacks that wait for the planner (a submission) run on a thread of their own. Every render
reads the room's newest view: a change marks ``"room"``, a seat's own change ``"seat"``.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from app.designer.panels.base import Panel, PanelContext, set_value
from app.designer.reveal import RevealDrawing, summary_html
from app.designer.room_seat import RoomSeat, tab_weights
from app.designer.text import html_text, md_text
from app.rooms.heatmap_scale import check_scale_top

if TYPE_CHECKING:
    from app.designer.panels.library import LibraryPanel
    from app.designer.room_link import RoomLinks
    from app.rooms.service import RoomService

ROOM_TAB = "Room"
PHASE_WORDS = {
    "lobby": "Waiting for the facilitator to open the weighing.",
    "weigh": "Weigh: set the severity values C in the Severity tab, then press Submit there.",
    "choose": "Choose: in the Choose tab, pick the less bad path of each pair.",
    "reveal": "Revealed: everyone's path is in the scene, coloured by manoeuvre; the Room tab has the numbers.",
    "closed": "The room is closed: its results stay as they are.",
}
PHASE_BUTTONS = {"lobby": "Phase → lobby (people join)", "weigh": "Phase → weigh (people submit)",
                 "choose": "Phase → choose (people choose between paths)",
                 "reveal": "Phase → reveal (everyone sees the results)", "closed": "Phase → closed (final)"}
CHOOSE_WORDS = ("*choose*: participants choose between pairs of paths; their choices reveal the values they "
                "act on.")
CONFIRM_CLOSE = "Click again to close the room for good"
PRINCIPLE_CHOICES = {"Everyone's harm counts (total)": "total",
                     "Spare the one hurt most (worst-off)": "worst_off"}
"""The principle selector's words, and the principle each sends."""
PRINCIPLE_WORDS = {p: words for words, p in PRINCIPLE_CHOICES.items()}
PRINCIPLE_HINT = ("Everyone's harm counts: the path with the least total severity (the paper's rule). Spare the "
                  "one hurt most: the path on which the person hurt most is hurt least.")
SCALE_PRESET_WORDS = ("", "preset")
"""What the facilitator types for the severity preset's heat-map scale (any case)."""
TAKEN_HINT = ("If that was you in a tab you closed, what you submitted there is kept; to weigh again here, "
              "join under another name (such as your name and a number).")


def _error(err: BaseException) -> str:
    """An error of the room service as one line of markdown."""
    return md_text(str(err) or type(err).__name__)


def _link(url: str, text: str) -> str:
    return f'<a href="{html_text(url)}" target="_blank" rel="noopener noreferrer">{html_text(text)}</a>'


class RoomLinePanel(Panel):
    """Above the tabs: which room, its phase and round, and who this tab is."""

    def __init__(self, ctx: PanelContext, seat: RoomSeat) -> None:
        super().__init__(ctx)
        self.seat = seat

    def build(self, gui: Any) -> None:
        self.line = gui.add_markdown(f"**Room {md_text(self.seat.code)}** · reading the room…")

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"room", "seat"}:
            return
        view, seat = self.seat.view, self.seat
        if view.room is None:
            self.line.content = f"**Room {md_text(seat.code)}** · {md_text(view.error or 'reading the room…')}"
            return
        r = view.room
        who = " · **you run this room**" if seat.facilitator else (
            f" · you are **{md_text(seat.name)}**" if seat.name else " · join under a name in the Room tab")
        words = "" if seat.facilitator else f"<br>{md_text(PHASE_WORDS.get(r.phase, ''))}"
        self.line.content = (f"**Room {md_text(r.code)}**: {md_text(r.title)} · phase **{md_text(r.phase)}**, "
                             f"round {r.round}{who}{words}")


class ParticipantPanel(Panel):
    """The Room tab of a participant: join under a name, then what this tab has submitted."""

    tab = ROOM_TAB

    def __init__(self, ctx: PanelContext, seat: RoomSeat) -> None:
        super().__init__(ctx)
        self.seat = seat

    def build(self, gui: Any) -> None:
        self.intro = gui.add_markdown(
            "You take part in a workshop: everyone weighs the same scene. Your weights (the severity values "
            "C) decide your car's path; at the reveal, the room sees every path at once.")
        self.name = gui.add_text("Your name", "", hint="1–40 characters. The facilitator sees it with your "
                                                       "weights after the reveal; the other participants do not.")
        self.join = gui.add_button("Join the room")
        self.status = gui.add_markdown(" ")
        self.join.on_click(lambda _e: self._join())

    def _join(self) -> None:
        from app.rooms.store import NameTaken

        if self.seat.name is not None:
            return
        try:
            name = self.seat.join(str(self.name.value))
        except NameTaken as err:
            self.status.content = f"! {_error(err)}. {md_text(TAKEN_HINT)}"
            return
        except Exception as err:  # a closed room, a bad name: the service's words
            self.status.content = f"! {_error(err)}"
            return
        self.status.content = f"✓ You joined as **{md_text(name)}**."
        self.ctx.mark("seat")

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"room", "seat"}:
            return
        seat, room = self.seat, self.seat.view.room
        joined = seat.name is not None
        self.name.visible = self.join.visible = not joined
        self.join.disabled = room is not None and room.phase == "closed"
        if joined:
            sub = seat.submitted
            done = (f" Your last submission (round {sub.round}): {md_text(sub.manoeuvre)} · "
                    f"{md_text(PRINCIPLE_WORDS[sub.principle])}." if sub else "")
            self.status.content = f"You are **{md_text(seat.name)}**.{done}"


class SubmitPanel(Panel):
    """At the top of the Severity tab: submit the tab's weights to the room (in phase ``weigh``)."""

    tab = "Severity"

    def __init__(self, ctx: PanelContext, seat: RoomSeat) -> None:
        super().__init__(ctx)
        self.seat = seat
        self._thread: threading.Thread | None = None
        self._starting = threading.Lock()
        self.note = ""
        """The last submission's outcome (markdown)."""

    def build(self, gui: Any) -> None:
        with gui.add_folder("Submit to the room"):
            self.state = gui.add_markdown("Join the room under a name first (Room tab).")
            self.principle = gui.add_dropdown(
                "Whose harm counts", tuple(PRINCIPLE_CHOICES),
                initial_value=PRINCIPLE_WORDS[self.ctx.session.scenario.principle], hint=PRINCIPLE_HINT)
            self.comment = gui.add_text("Why? (optional)", "", multiline=True,
                                        hint="A sentence for the discussion; it goes into the facilitator's report")
            self.button = gui.add_button("Submit my weights", disabled=True,
                                         hint="Sends the severity values C of this tab (never the scene)")
        self.button.on_click(lambda _e: self.submit())
        self.principle.on_update(lambda _e: self._principle_chosen())
        self._followed = self.ctx.session.scenario.principle
        """The working copy's principle the selector was last set to follow."""

    def _principle_chosen(self) -> None:
        """The selector changed: the working copy takes the principle (its path is re-planned under it)."""
        if self.ctx.quiet.active:
            return
        words = str(self.principle.value)
        principle = PRINCIPLE_CHOICES.get(words)
        if principle is None or principle == self.ctx.session.scenario.principle:
            return
        out = self.ctx.session.edit(f"principle: {words}", lambda d: d.__setitem__("principle", principle))
        if not out.ok:
            self.note = "! " + md_text("; ".join(out.errors))
            with self.ctx.quiet():  # the selector shows the working copy's principle again
                set_value(self.principle, PRINCIPLE_WORDS[self.ctx.session.scenario.principle])
            self.ctx.mark("seat", "scenario")

    @property
    def busy(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def why_not(self) -> str | None:
        """Why this tab cannot submit now (plain text), or None."""
        room = self.seat.view.room
        if self.seat.participant_id is None:
            return "Join the room under a name first (Room tab)."
        if room is None:
            return "Reading the room…"
        if self.busy:
            return "Submitting… your weights are being planned."
        if room.phase != "weigh":
            return {"lobby": "Submitting opens when the facilitator starts the weighing.",
                    "reveal": "The results are revealed: submitting opens again in the next round.",
                    "choose": "The room is choosing between paths (Choose tab): submitting is open in phase weigh.",
                    "closed": "The room is closed."}.get(room.phase, f"The room is in phase {room.phase}.")
        return None

    def submit(self) -> None:
        """Submit the working copy's weights on a thread of its own (the plan takes a while); one
        submission at a time."""
        with self._starting:
            reason = self.why_not()
            if reason is None:
                scenario, comment = self.ctx.session.scenario, str(self.comment.value)
                self._thread = threading.Thread(target=self._run, args=(scenario, comment), daemon=True,
                                                name=f"designer-submit-{self.ctx.client.client_id}")
                self._thread.start()
        if reason is not None:
            self.note = f"! {md_text(reason)}"
        self.ctx.mark("seat")

    def _run(self, scenario: Any, comment: str) -> None:
        try:
            done = self.seat.submit(scenario, comment)
            self.note = (f"✓ submitted (round {done.round}): {md_text(done.manoeuvre)} · "
                         f"{md_text(PRINCIPLE_WORDS[done.principle])}")
        except Exception as err:  # the phase moved on, the planner is busy, ...: say so
            self.note = f"! not submitted: {_error(err)}"
        self.ctx.message(self.note)
        self.ctx.mark("seat")

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"room", "seat", "scenario"}:
            return
        reason, room, sub = self.why_not(), self.seat.view.room, self.seat.submitted
        scenario = self.ctx.session.scenario
        self.button.disabled = reason is not None
        if scenario.principle != self._followed:  # the working copy's principle changed (an undo, ...)
            # (only then: a choice the participant just made, not yet applied, is left as it is)
            self._followed = scenario.principle
            with self.ctx.quiet():
                set_value(self.principle, PRINCIPLE_WORDS[scenario.principle])
        lines = [self.note] if self.note else []
        if sub is not None and (sub.weights, sub.principle) != (tab_weights(scenario), scenario.principle):
            lines.append("Your weights or whose harm counts changed since that submission: submit again to "
                         "replace it.")
        if reason is not None:
            lines.append(md_text(reason))
        elif room is not None and (sub is None or sub.round != room.round):
            lines.append(f"You have not submitted in round {room.round} yet: set your weights, then press Submit.")
        self.state.content = "\n\n".join(lines)

    @property
    def threads(self) -> tuple[threading.Thread, ...]:
        return (self._thread,) if self._thread is not None else ()


def answered_line(pairs: int | None, answered: tuple[int, ...]) -> str:
    """The facilitator's count in ``choose`` (markdown): how many answered how many of the pairs."""
    if pairs is None:
        return "The pairs are being prepared (planning the paths takes a few seconds)…"
    if not answered:
        return f"Nobody has answered yet ({pairs} pairs each)."
    counts = sorted(set(answered), reverse=True)
    parts = [f"**{answered.count(n)}** answered {'all ' if n == pairs else ''}{n} of {pairs} pairs" for n in counts]
    return "Choices: " + " · ".join(parts) + " (the estimates come at the reveal)."


class FacilitatorPanel(Panel):
    """The Room tab of the facilitator: the links, who joined and submitted, phases and rounds."""

    tab = ROOM_TAB

    def __init__(self, ctx: PanelContext, seat: RoomSeat) -> None:
        super().__init__(ctx)
        self.seat = seat
        self._closing = False

    def build(self, gui: Any) -> None:
        self.links = gui.add_html(self._links_html())
        self.counts = gui.add_markdown("reading the room…")
        self.phase: dict[str, Any] = {}
        for p, label in PHASE_BUTTONS.items():
            self.phase[p] = gui.add_button(label)
            if p == "choose":
                gui.add_markdown(CHOOSE_WORDS)
        self.next = gui.add_button("Next round (everyone weighs again)")
        with gui.add_folder("Heat-map colour scale"):
            self.scale_line = gui.add_markdown(" ")
            self.scale_top = gui.add_text("Room's heat-map top [C·m/s]", "", hint=(
                "A number: every tab's heat-map has this top colour, so everyone's colours mean the same. "
                "Empty or 'preset': the severity preset's top"))
            self.scale_set = gui.add_button("Set the room's heat-map scale")
        self.msg = gui.add_markdown(" ")
        for p, b in self.phase.items():
            b.on_click(self._phase_cb(p))
        self.next.on_click(lambda _e: self._act(self.seat.next_round, "next round started"))
        self.scale_set.on_click(lambda _e: self._act(self._set_scale, "heat-map scale set for the room"))

    def _set_scale(self) -> None:
        """The room takes the typed top (ValueError names a bad one)."""
        typed = str(self.scale_top.value).strip()
        top = None if typed.lower() in SCALE_PRESET_WORDS else check_scale_top(typed)
        self.seat.set_heatmap_scale(top)

    def _links_html(self) -> str:
        links = self.seat.report_links()
        return ('<div style="font-size:0.9em;line-height:1.5">'
                f"<b>Participants open</b> {_link(links['join'], links['join'])} (show it on the projector)<br>"
                f"<b>Your facilitator link</b>: {_link(links['facilitator'], 'open in a new tab')} — it holds the "
                "room's key: whoever has it runs the room, so do not show it<br>"
                f"<b>Report</b> (every round): {_link(links['csv'], 'CSV')} · {_link(links['html'], 'web page')}"
                "</div>")

    def _phase_cb(self, phase: str) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            if phase == "closed" and not self._closing:
                self._closing = True
                self.phase["closed"].label = CONFIRM_CLOSE
                return
            self._act(lambda: self.seat.set_phase(phase), f"phase {phase}")

        return cb

    def _act(self, fn: Callable[[], None], done: str) -> None:
        self._closing = False
        self.phase["closed"].label = PHASE_BUTTONS["closed"]
        try:
            fn()
        except Exception as err:
            self.msg.content = f"! {_error(err)}"
            return
        self.msg.content = f"✓ {md_text(done)}"

    def render(self, dirty: set[str]) -> None:
        if not dirty & {"room", "seat"}:
            return
        view = self.seat.view
        room = view.room
        if room is None:
            self.counts.content = md_text(view.error or "reading the room…")
            return
        self.counts.content = (f"**{room.participants}** joined · **{room.submitted}** of them submitted in "
                               f"round {room.round}" + ("" if view.shown else " (names are shown at the reveal)")
                               + (f"<br>{self._choosing_line()}" if room.phase == "choose" else ""))
        closed = room.phase == "closed"
        for p, b in self.phase.items():  # choose again: its pairs could not be made, try again
            b.disabled = closed or (p == room.phase and not (p == "choose" and view.pairs_error))
        self.next.disabled = self.scale_set.disabled = closed
        top = room.heatmap_scale
        self.scale_line.content = ("Every tab's heat-map: " + (f"top **{top:g} C·m/s**, set by you" if top is not None
                                                               else "the severity preset's scale"))


    def _choosing_line(self) -> str:
        view = self.seat.view
        if view.pairs_error:
            return f"! {md_text(view.pairs_error)}"
        return answered_line(view.pairs, view.answered)


class RevealPanel(Panel):
    """From ``reveal`` on: every path in the scene and the summary in the Room tab; cleared on leaving."""

    tab = ROOM_TAB

    def __init__(self, ctx: PanelContext, seat: RoomSeat) -> None:
        super().__init__(ctx)
        self.seat = seat
        self.drawing = RevealDrawing(ctx.client.scene)
        self._was_shown = False
        self.revealed_at: dict[int, float] = {}
        """Round -> time.perf_counter() when its reveal drawing was handed to viser (for tests and the benchmark)."""

    @property
    def active(self) -> bool:
        """Whether the room's results are shown (the tab's own plan is hidden meanwhile)."""
        return self.seat.view.shown

    def build(self, gui: Any) -> None:
        self.summary = gui.add_html("")

    def render(self, dirty: set[str]) -> None:
        if "room" not in dirty:
            return
        view = self.seat.view
        if view.shown != self._was_shown:  # the tab's own plan hides at the reveal and comes back after it
            self._was_shown = view.shown
            self.ctx.mark("reveal")
        if not view.shown:
            self.drawing.clear()
            self.summary.content = ""
            return
        if view.results is None:
            self.summary.content = (f"! {html_text(view.error)}" if view.error else
                                    "<b>Revealing…</b> planning the group's weights.")
            return
        self.drawing.show(view.results, self.seat.participant_id)
        names = view.names if self.seat.facilitator else None
        self.summary.content = summary_html(view.results, self.seat.participant_id, names)
        self.revealed_at.setdefault(int(view.results.get("round", 0)), time.perf_counter())


class RoomStartPanel(Panel):
    """The Library tab's "Start a room from this scenario": where the library needs the token, so
    does this (the tab's write lock)."""

    tab = "Library"

    def __init__(self, ctx: PanelContext, rooms: RoomService, library: LibraryPanel, links: RoomLinks) -> None:
        super().__init__(ctx)
        self.rooms, self.library, self.room_links = rooms, library, links

    def build(self, gui: Any) -> None:
        with gui.add_folder("Workshop room"):
            gui.add_markdown("Put this scenario before a room: participants weigh it and submit, you reveal "
                             "everyone's paths together.")
            self.title = gui.add_text("Room title", "", hint="Default: the scenario's name")
            self.start = gui.add_button("Start a room from this scenario", disabled=not self.library.unlocked)
            self.links = gui.add_html("" if self.library.unlocked else
                                      "Starting a room needs the facilitator's token (unlock saving above).")
        self.start.on_click(lambda _e: self.create())

    def create(self) -> tuple[str, str] | None:
        """Make a room of the working copy; its code and key (also shown as links), or None."""
        if not self.library.unlocked:
            self.links.content = "! Starting a room needs the facilitator's token: unlock saving above first."
            return None
        scenario = self.ctx.session.scenario
        src = self.ctx.session.source
        source = "designer" + (f" from {src[0]}@{src[1]}" if src else "")
        try:
            code, key = self.rooms.create(scenario, str(self.title.value).strip()[:200], source[:200])
        except Exception as err:
            self.links.content = f"! the room could not be made: {html_text(err)}"
            return None
        join, fac = self.room_links.join(code), self.room_links.facilitator(code, key)
        self.links.content = (
            f'<div style="line-height:1.5">✓ Room <b>{html_text(code)}</b> is in the lobby.<br>'
            f"<b>Participants open</b> {_link(join, join)}<br>"
            f"<b>You open</b> {_link(fac, 'the facilitator link')} — it holds the room's key: whoever has it "
            "runs the room, so keep it to yourself.</div>")
        return code, key

    def render(self, dirty: set[str]) -> None:
        if "unlocked" in dirty and self.library.unlocked and self.start.disabled:
            self.start.disabled = False
            self.links.content = ""


def room_panels(ctx: PanelContext, seat: RoomSeat) -> tuple[RoomLinePanel, Panel, RevealPanel, list[Panel]]:
    """A room tab's panels: the line, the Room tab's own, the reveal, and the Severity tab's Submit
    (a participant's)."""
    line = RoomLinePanel(ctx, seat)
    own: Panel = FacilitatorPanel(ctx, seat) if seat.facilitator else ParticipantPanel(ctx, seat)
    severity: list[Panel] = [] if seat.facilitator else [SubmitPanel(ctx, seat)]
    return line, own, RevealPanel(ctx, seat), severity
