"""Plain data types passed between the world, the policies and the records."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ssr.core.geometry import PRIMITIVES, flat_index


@dataclass(frozen=True)
class Action:
    """One primitive action on the heightmap grid.

    primitive: "grasp" or "place"; rot in [0, R); row, col in [0, px).
    """

    primitive: str
    rot: int
    row: int
    col: int

    def validate(self, n_rotations: int, px: int) -> "Action":
        """Raise ValueError naming the valid range if any index is out of range."""
        if self.primitive not in PRIMITIVES:
            raise ValueError(f"unknown primitive {self.primitive!r}; valid: {', '.join(PRIMITIVES)}")
        for name, value, hi in (("rot", self.rot, n_rotations), ("row", self.row, px), ("col", self.col, px)):
            if not (0 <= int(value) < hi):
                raise ValueError(f"invalid action index {name}={value}: valid range is 0..{hi - 1}")
        return self

    def flat(self, px: int) -> int:
        return flat_index(self.rot, self.row, self.col, px)

    def to_dict(self) -> dict:
        return {"primitive": self.primitive, "rot": int(self.rot), "row": int(self.row), "col": int(self.col)}


@dataclass
class Observation:
    """What a policy sees before an action.

    color: (px, px, 3) uint8 RGB heightmap.
    depth: (px, px, 3) float32 heights in metres above the table: [d_t, d_{t-1}, d_{t-2}]
        (the first frames of a trial repeat the initial one).
    progress: task progress 1..4 from the scripted observer.
    holding: True when the last grasp succeeded and nothing has been placed since, so the
        next primitive is "place".
    """

    color: np.ndarray
    depth: np.ndarray
    progress: int
    holding: bool
    info: dict = field(default_factory=dict)

    @property
    def primitive(self) -> str:
        return "place" if self.holding else "grasp"

    @property
    def height(self) -> np.ndarray:
        """(px, px) float32 current height map (channel 0 of depth)."""
        return self.depth[..., 0]
