"""The original trainer's reload rule: when the running success rates fall sharply below their
best, go back to the snapshot that set the best trial success (``docs/original_protocol.md``).

Rule, checked after every action once ``RELOAD_AFTER_ACTIONS`` actions are done: reload when
``(best - 0.1) * scale > current`` for any running rate, with scale 0.9 for trial success and 0.6
for grasp and place success. Running rates are over the last ``TRIAL_WINDOW`` training trials and
the last ``PRIMITIVE_WINDOW`` grasps and places; a rate counts (for its best and for the rule)
only once its window is full. A reload empties the windows, so the rule is judged again only
on actions taken after it, never on the collapse that caused it.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

RELOAD_AFTER_ACTIONS = 1000
MARGIN = 0.1
SCALES = {"trial": 0.9, "grasp": 0.6, "place": 0.6}
TRIAL_WINDOW, PRIMITIVE_WINDOW = 20, 100


def declined(best: dict[str, float], current: dict[str, float]) -> list[str]:
    """Names of the rates ("trial", "grasp", "place") with ``(best - 0.1) * scale > current``.
    A rate missing from either dict (window not yet full) never counts as declined."""
    return [k for k, scale in SCALES.items()
            if k in best and k in current and (best[k] - MARGIN) * scale > current[k]]


@dataclass
class DeclineWatch:
    """Running rates, their bests and the reload decision of one training run.

    ``record(kind, success)`` after each grasp / place (kind "grasp" / "place") and after each
    finished trial (kind "trial"); ``check(actions)`` -> the declined rates ([] = keep going).
    ``new_best_trial`` is set by ``record`` when the running trial success reached a new best:
    the trainer then snapshots its weights as the reload target."""

    windows: dict = field(default_factory=lambda: {"trial": deque(maxlen=TRIAL_WINDOW),
                                                   "grasp": deque(maxlen=PRIMITIVE_WINDOW),
                                                   "place": deque(maxlen=PRIMITIVE_WINDOW)})
    best: dict = field(default_factory=dict)
    new_best_trial: bool = False

    def current(self) -> dict[str, float]:
        """The running rates whose windows are full."""
        return {k: sum(w) / len(w) for k, w in self.windows.items() if len(w) == w.maxlen}

    def record(self, kind: str, success: bool) -> None:
        self.windows[kind].append(bool(success))
        rate = self.current().get(kind)
        if rate is not None and rate > self.best.get(kind, -1.0):
            self.best[kind] = rate
            self.new_best_trial = self.new_best_trial or kind == "trial"

    def check(self, actions: int) -> list[str]:
        if actions < RELOAD_AFTER_ACTIONS:
            return []
        return declined(self.best, self.current())

    def after_reload(self) -> None:
        for w in self.windows.values():
            w.clear()

    def state_dict(self) -> dict:
        return {"windows": {k: list(w) for k, w in self.windows.items()}, "best": dict(self.best)}

    def load_state_dict(self, state: dict) -> None:
        for k, values in state.get("windows", {}).items():
            self.windows[k].clear()
            self.windows[k].extend(bool(v) for v in values)
        self.best = {k: float(v) for k, v in state.get("best", {}).items()}
