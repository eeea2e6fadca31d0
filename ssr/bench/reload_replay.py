"""Where would the reload rule first fire on a training's learning curve? (issue 20)

    python -m ssr.bench.reload_replay [CURVE.csv ...]   # default: checkpoints/retrain/cpu/spotq-*-s*.curve.csv

Feeds each curve's trial ends (``actions``, ``success``) to ``ssr.methods.spotq.reload.DeclineWatch``
as the trainer does and prints the action count of the rule's first firing, or ``-``. Only the
first firing can be replayed: after a reload the real training goes on from other weights. Grasp
and place events are not in a curve, so only the trial rate is judged (every recorded reload of the
retrained cpu policies fired on it). Compare with the sidecar's ``reloads``.
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

from ssr.core.provenance import REPO
from ssr.methods.spotq.reload import DeclineWatch


def first_firing(curve: Path) -> int | None:
    """The action count at which the rule would first fire on ``curve``'s trial ends (None: never)."""
    watch = DeclineWatch()
    with curve.open(newline="") as f:
        for row in csv.DictReader(f):
            actions = int(row["actions"])
            watch.record("trial", row["success"] == "1", actions)
            if watch.check(actions):
                return actions
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("curves", nargs="*", type=Path)
    args = ap.parse_args(argv)
    curves = args.curves or sorted((REPO / "checkpoints" / "retrain" / "cpu").glob("spotq-*-s[0-9].curve.csv"))
    if not curves:
        print("error: no learning curves given or found", file=sys.stderr)
        return 2
    print("| curve | first firing (actions) |\n|---|---|")
    for curve in curves:
        try:
            fired = first_firing(curve)
        except (OSError, KeyError, ValueError) as e:
            print(f"error: {curve}: not a learning curve with actions and success columns ({e})", file=sys.stderr)
            return 2
        print(f"| {curve.name} | {'-' if fired is None else f'{fired:,}'} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
