"""Sanity bounds: the scripted oracle (privileged: reads true block poses) and a random policy."""
from __future__ import annotations

import numpy as np

from ssr.core.config import Profile
from ssr.core.types import Action, Observation
from ssr.world.demonstrator import Oracle
from ssr.world.tasks import TASK_SPECS


class _Scripted:
    """What the harness reads from a policy without learned parts (``ssr.methods.protocol.Policy``):
    no training, no annotated actions, no checkpoint or demo files."""

    train_steps = 0
    annotated_actions = 0

    @property
    def checkpoint_hashes(self) -> dict[str, str]:
        return {}

    @property
    def demo_hashes(self) -> dict[str, str]:
        return {}


class OraclePolicy(_Scripted):
    """The scripted demonstrator as a method. Needs ``trial_info["world"]`` (the BlockWorld)."""

    method = "oracle"

    def __init__(self, task: str):
        self.task = task
        self.oracle: Oracle | None = None

    def reset(self, trial_info: dict) -> None:
        world = trial_info.get("world")
        if world is None:
            raise ValueError("the oracle is privileged: reset() needs trial_info['world'] (the BlockWorld)")
        seed = int(trial_info.get("seed", 0))
        variants = TASK_SPECS[self.task].variants
        self.oracle = Oracle(world, variants[seed % len(variants)], seed)

    def act(self, obs: Observation) -> tuple[Action, dict]:
        action = self.oracle.act(obs)
        return action, {"method": self.method, "variant": self.oracle.variant,
                        "points": [{"px": [action.row, action.col], "label": "oracle", "score": 1.0}]}


class RandomPolicy(_Scripted):
    """Uniformly random (rot, row, col) for the primitive the world expects; seeded per trial."""

    method = "random"

    def __init__(self, profile: Profile, seed: int = 0):
        self.R, self.px = profile.world.n_rotations, profile.world.heightmap_px
        self.rng = np.random.default_rng(seed)

    def reset(self, trial_info: dict) -> None:
        self.rng = np.random.default_rng([int(trial_info.get("seed", 0)), 11])

    def act(self, obs: Observation) -> tuple[Action, dict]:
        rot, row, col = (int(v) for v in self.rng.integers([0, 0, 0], [self.R, self.px, self.px]))
        return Action(obs.primitive, rot, row, col), {"method": self.method,
                                                      "points": [{"px": [row, col], "label": "random", "score": 0.0}]}
