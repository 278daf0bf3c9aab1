"""``action/color.json``: HOI4D's action events, in either schema and on any clock, as frame ranges.

- Schema A: ``{"info": {"duration": 20.0}, "events": [{"event", "startTime", "endTime"}, …]}``.
- Schema B: ``{"info": {"Duration": …}, "markResult": {"marks": [{"event", "hdTimeStart", "hdTimeEnd"}, …]}}``.
- Times map to frames with ``frame = t × T / duration`` (T = the clip's frame count), which covers the
  files whose 20 s videos carry a 10 s clock. A missing duration means the video's own ``T / 15`` s.
- Event names are kept as stored (mixed case) and matched through :func:`event_key` (lower case, letters
  only), so 'Pickup', 'pick up' and 'PickUp' are one event.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

FPS = 15

# Events in which the hand touches the object (keys, see event_key); everything else is no-contact.
CONTACT_EVENTS = frozenset(
    {
        "grasp", "pickup", "carry", "putdown", "carrywithbothhands", "carrybothhands", "open", "close", "push",
        "pull", "dump", "cut", "papercut", "press", "binding", "turnontheswitch", "turnon", "turnoff",
        "smash", "dig", "decap", "pour", "clamp", "hold",
    }
)
NO_CONTACT_EVENTS = frozenset({"rest", "reachout", "stop", "go", "lookaround", "read", "sit", "squat"})


class ActionError(ValueError):
    """A color.json that cannot give events (names the file)."""


@dataclass(frozen=True)
class ActionEvent:
    """An event over frames ``[start, end)``; ``name`` as stored."""

    name: str
    start: int
    end: int

    @property
    def key(self) -> str:
        return event_key(self.name)

    @property
    def is_contact(self) -> bool:
        return self.key in CONTACT_EVENTS


@dataclass(frozen=True)
class InteractionWindow:
    """A maximal run of consecutive contact events; ``event`` is the first one's name."""

    event: str
    start: int
    end: int
    events: tuple[str, ...]


def event_key(name: str) -> str:
    """'Pick up' → 'pickup', 'turn&on&the&switch' → 'turnontheswitch'."""
    return re.sub(r"[^a-z]", "", name.lower())


def read_events(path: Path, num_frames: int) -> list[ActionEvent]:
    """Events of ``path`` as frame ranges of a clip with ``num_frames`` frames, sorted by start."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise ActionError(f"{path}: cannot read ({exc})") from exc
    if not text.strip():
        raise ActionError(f"{path}: empty action file (no events)")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ActionError(f"{path}: not valid JSON ({exc})") from exc
    return parse_events(doc, num_frames, str(path))


def parse_events(doc: object, num_frames: int, source: str = "color.json") -> list[ActionEvent]:
    """See :func:`read_events`; ``doc`` is the parsed JSON."""
    if not isinstance(doc, dict):
        raise ActionError(f"{source}: expected a JSON object, got {type(doc).__name__}")
    info = doc.get("info") if isinstance(doc.get("info"), dict) else {}
    duration = next((info[k] for k in info if k.lower() == "duration"), None)
    if "events" in doc:
        raw, start_key, end_key = doc["events"], "startTime", "endTime"
    elif isinstance(doc.get("markResult"), dict) and "marks" in doc["markResult"]:
        raw, start_key, end_key = doc["markResult"]["marks"], "hdTimeStart", "hdTimeEnd"
    else:
        raise ActionError(f"{source}: no 'events' (schema A) or 'markResult.marks' (schema B)")
    if not isinstance(raw, list) or not raw:
        raise ActionError(f"{source}: the event list is empty")
    try:
        duration = float(duration) if duration is not None else num_frames / FPS
    except (TypeError, ValueError):
        raise ActionError(f"{source}: duration {duration!r} is not a number") from None
    if duration <= 0:
        raise ActionError(f"{source}: duration {duration} is not positive")
    per_second = num_frames / duration
    events = []
    for i, ev in enumerate(raw):
        try:
            name = str(ev["event"])
            t0, t1 = float(ev[start_key]), float(ev[end_key])
        except (KeyError, TypeError, ValueError):
            raise ActionError(f"{source}: event {i} lacks 'event'/'{start_key}'/'{end_key}': {ev!r}") from None
        start = min(max(int(round(t0 * per_second)), 0), num_frames)
        end = min(max(int(round(t1 * per_second)), 0), num_frames)
        if end > start:
            events.append(ActionEvent(name, start, end))
    if not events:
        raise ActionError(f"{source}: no event covers any frame")
    return sorted(events, key=lambda e: (e.start, e.end))


def interaction_windows(events: list[ActionEvent]) -> list[InteractionWindow]:
    """Merge consecutive contact events (Grasp → Pickup → carry → putdown) into interaction windows."""
    windows: list[InteractionWindow] = []
    run: list[ActionEvent] = []
    for ev in [*events, None]:
        if ev is not None and ev.is_contact and (not run or ev.start <= run[-1].end + 1):
            run.append(ev)
            continue
        if run:
            windows.append(InteractionWindow(run[0].name, run[0].start, run[-1].end, tuple(e.name for e in run)))
            run = []
        if ev is not None and ev.is_contact:
            run.append(ev)
    return windows
