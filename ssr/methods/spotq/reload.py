"""The original trainer's reload rule: when the running success rates fall sharply below their
best, go back to the snapshot that set the best trial success (``docs/original_protocol.md``).

Rule, checked at the end of each training trial once ``RELOAD_AFTER_ACTIONS`` actions are done:
reload when ``(best - 0.1) * scale > current`` for any running rate, with scale 0.9 for trial
success and 0.6 for grasp and place success.

Running rates are over the last ``WINDOW_ACTIONS`` actions, the original's plot window: trial
success = successful / finished trials among the trials that ended in the window, grasp (place)
success = successful / all grasps (places) in it. A rate counts once the window spans a full
``WINDOW_ACTIONS`` actions since the start or the last reload and holds ``MIN_EVENTS`` events of
its kind. A reload empties the window, so the rule is judged again only on actions taken after it,
never on the collapse that caused it.

**Project choice: the trial rate's window reaches back to the last ``MIN_EVENTS`` trials** when
fewer than that ended in the last ``WINDOW_ACTIONS`` actions (since the start or the last reload).
Without it the rule is blind to a collapse into long trials: unstack seed 2 (2026-12-25) fell from
0.8-1.0 trial success to 0.15-0.3 in 100-action loops at 7-10k actions, with 5-7 trials a window,
and the rule first fired at 17,267. Replayed on the twelve retrained cpu curves, the rule without
this reach fires first exactly where the trainings did (unstack s2 17,267, vertical square s2
15,322, no other); with it, unstack s2 fires at 7,961, unstack s1 at 17,083 (after its shipped 8k
snapshot was validated) and the others as before (``python -m ssr.bench.reload_replay``). Only
the trial rate reaches back: grasps and places come several to a trial.

**Project choice: the rule is judged on 95% Wilson bounds**, ``best`` = the best lower bound any
window reached and ``current`` = the upper bound of the current window. On point rates, ``best`` is
the maximum of many noisy windows, and a process that does not change at all fires the rule almost
every time it may. Simulated runs of 20k actions at a constant trial success of 0.3-0.8 (trials of
8-20 actions, 5 seeds each) fired 18-36 times each on point rates; on the bounds, 17 of the 20 runs
never fired (the others 1, 2 and 11 times: a lucky streak of 18 of 19 set a high best). A collapse
from 0.9, 0.75 or 0.7 to under a third of it still fires within 1000 actions
(``tests/test_spotq_reload.py``). The literal rule, on 20-trial windows, fired 118 and 124 times in
the first 20k-action cpu trainings (stack and vertical square, seed 0).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from ssr.core.stats import wilson

RELOAD_AFTER_ACTIONS = 1000
WINDOW_ACTIONS = 500
MIN_EVENTS = 10
MARGIN = 0.1
SCALES = {"trial": 0.9, "grasp": 0.6, "place": 0.6}


def declined(best: dict[str, float], current: dict[str, float]) -> list[str]:
    """Names of the rates ("trial", "grasp", "place") with ``(best - 0.1) * scale > current``.
    A rate missing from either dict (no full window yet) never counts as declined."""
    return [k for k, scale in SCALES.items()
            if k in best and k in current and (best[k] - MARGIN) * scale > current[k]]


@dataclass
class DeclineWatch:
    """Running rates, their bests and the reload decision of one training run.

    ``record(kind, success, action)`` after each grasp / place (kind "grasp" / "place") and after
    each finished trial (kind "trial"), ``action`` being the run's action count then;
    ``check(actions)`` -> the declined rates ([] = keep going). ``new_best_trial`` is set by
    ``record`` when the trial rate's lower bound reached a new best: the trainer then snapshots
    its weights as the reload target."""

    events: deque = field(default_factory=deque)     # (action, kind, success), oldest first
    since: int = 0                                    # action count at the start or the last reload
    latest: int = 0
    best: dict = field(default_factory=dict)          # kind -> best Wilson lower bound of a window
    new_best_trial: bool = False
    _tally: dict = field(default_factory=dict)        # kind -> [successes, events] of ``events``
    recent_trials: deque = field(default_factory=lambda: deque(maxlen=MIN_EVENTS))  # their successes, newest last

    def counts(self) -> dict[str, tuple[int, int]]:
        """kind -> (successes, events) in the current window, full or not."""
        return {k: (s, n) for k, (s, n) in self._tally.items() if n}

    def _count(self, kind: str, success: bool, sign: int) -> None:
        tally = self._tally.setdefault(kind, [0, 0])
        tally[0] += sign * success
        tally[1] += sign

    def point_rates(self) -> dict[str, float]:
        """kind -> success rate in the current window, full or not (for the progress bar)."""
        return {k: s / n for k, (s, n) in self.counts().items()}

    def current(self) -> dict[str, tuple[int, int]]:
        """(successes, events) of the rates that count: the window spans ``WINDOW_ACTIONS`` since
        the start or the last reload and holds ``MIN_EVENTS`` events of the kind."""
        if self.latest - self.since < WINDOW_ACTIONS:
            return {}
        counts = self.counts()
        if counts.get("trial", (0, 0))[1] < MIN_EVENTS and len(self.recent_trials) == MIN_EVENTS:
            counts["trial"] = (sum(self.recent_trials), MIN_EVENTS)   # long trials: the last MIN_EVENTS
        return {k: c for k, c in counts.items() if c[1] >= MIN_EVENTS}

    def record(self, kind: str, success: bool, action: int) -> None:
        if kind not in SCALES:
            raise ValueError(f"unknown rate {kind!r}; expected one of {sorted(SCALES)}")
        self.latest = int(action)
        self.events.append((self.latest, kind, bool(success)))
        self._count(kind, bool(success), +1)
        if kind == "trial":
            self.recent_trials.append(bool(success))
        while self.events and self.events[0][0] <= self.latest - WINDOW_ACTIONS:
            _, old_kind, old_success = self.events.popleft()
            self._count(old_kind, old_success, -1)
        counted = self.current().get(kind)
        if counted is not None:
            low = wilson(*counted)[0]
            if low > self.best.get(kind, -1.0):
                self.best[kind] = low
                self.new_best_trial = self.new_best_trial or kind == "trial"

    def upper_bounds(self) -> dict[str, float]:
        return {k: wilson(*c)[1] for k, c in self.current().items()}

    def check(self, actions: int) -> list[str]:
        if actions < RELOAD_AFTER_ACTIONS:
            return []
        return declined(self.best, self.upper_bounds())

    def after_reload(self, actions: int) -> None:
        self.events.clear()
        self._tally.clear()
        self.recent_trials.clear()
        self.since = self.latest = int(actions)

    def state_dict(self) -> dict:
        return {"events": [list(e) for e in self.events], "since": self.since, "latest": self.latest,
                "best": dict(self.best), "recent_trials": list(self.recent_trials)}

    def load_state_dict(self, state: dict) -> None:
        """Restore a ``state_dict``; a state from the earlier 20-trial rule (no "events") starts
        a fresh window at its last action, with no bests."""
        self.events = deque((int(a), str(k), bool(s)) for a, k, s in state.get("events", []))
        self._tally = {}
        for _, kind, ok in self.events:
            self._count(kind, ok, +1)
        self.latest = int(state.get("latest", 0))
        self.since = int(state.get("since", self.latest))
        self.best = {k: float(v) for k, v in state.get("best", {}).items()} if "events" in state else {}
        # a state from before the reach back: the trials its window still holds
        recent = state.get("recent_trials", [ok for _, kind, ok in self.events if kind == "trial"])
        self.recent_trials = deque((bool(x) for x in recent), maxlen=MIN_EVENTS)
