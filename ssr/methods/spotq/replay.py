"""Surprise-prioritised experience replay (``docs/original_protocol.md`` §5).

Each entry is one executed action: the observation before it (colour uint8, depth float16
metres), the action, its success flag, its progress reward, its label and the network's last
predicted Q at the action. Labels start as the two-step label; when the action's trial ends
``complete_trial`` replaces them with the SPOT trial reward and marks the entries replayable.

Sampling (``sample``): with probability ``p_all`` = 0.05 from every replayable entry, else
from entries of the same primitive whose success flag is the opposite of the latest action's
outcome (falling back to every replayable entry when there are none); the candidates are
sorted by surprise |predicted - label| ascending and the index round(u (n - 1)) is taken with
u ~ power(a=2) (density 2u on [0, 1]), which favours surprising entries. Only entries of
completed trials are replayable when ``use_trial_reward`` (the SPOT setting).

The buffer is a ring of ``capacity`` entries; the oldest is overwritten first.
Memory per entry: px * px * 3 * (1 + 2) bytes (37 KB at 64 px, 452 KB at 224 px).
"""
from __future__ import annotations

import numpy as np
import torch

from ssr.core.geometry import PRIMITIVES
from ssr.core.types import Action

P_ALL = 0.05
POWER_A = 2.0
_SCALARS = {"prim": np.int8, "rot": np.int16, "row": np.int16, "col": np.int16, "success": np.bool_,
            "reward": np.float32, "label": np.float32, "predicted": np.float32, "trial": np.int64,
            "complete": np.bool_, "action_id": np.int64}


class ReplayBuffer:
    """Ring buffer of executed actions with surprise-prioritised sampling (see module docstring)."""

    def __init__(self, px: int, capacity: int, use_trial_reward: bool = True):
        if capacity < 1:
            raise ValueError(f"replay capacity={capacity} must be >= 1")
        self.px, self.capacity, self.use_trial_reward = int(px), int(capacity), bool(use_trial_reward)
        self.color = np.zeros((capacity, px, px, 3), np.uint8)
        self.depth = np.zeros((capacity, px, px, 3), np.float16)
        self.f = {k: np.zeros(capacity, dt) for k, dt in _SCALARS.items()}
        self.n_added = 0  # total ever added; slot of entry i is i % capacity

    def __len__(self) -> int:
        return min(self.n_added, self.capacity)

    @staticmethod
    def entry_bytes(px: int) -> int:
        return px * px * 3 * 3 + 40

    def add(self, color: np.ndarray, depth: np.ndarray, action: Action, success: bool, reward: float,
            label: float, predicted: float, trial: int) -> int:
        """Store one executed action; returns its slot. color (px,px,3) uint8, depth (px,px,3) m."""
        shape = (self.px, self.px, 3)
        if color.shape != shape or depth.shape != shape:
            raise ValueError(f"replay expects colour and depth of shape {shape}; got {color.shape}, {depth.shape}")
        slot = self.n_added % self.capacity
        self.color[slot] = color
        self.depth[slot] = depth.astype(np.float16)
        values = {"prim": PRIMITIVES.index(action.primitive), "rot": action.rot, "row": action.row, "col": action.col,
                  "success": success, "reward": reward, "label": label, "predicted": predicted, "trial": trial,
                  "complete": False, "action_id": self.n_added}
        for k, v in values.items():
            self.f[k][slot] = v
        self.n_added += 1
        return slot

    def complete_trial(self, slots: list[int], action_ids: list[int], labels: list[float]) -> None:
        """Set the trial-reward labels of one finished trial and make its entries replayable.

        slots/action_ids: as returned/assigned by ``add``; entries already overwritten by newer
        ones (capacity smaller than the trial) are skipped."""
        if not (len(slots) == len(action_ids) == len(labels)):
            raise ValueError("slots, action_ids and labels must have the same length")
        for s, a, y in zip(slots, action_ids, labels):
            if self.f["action_id"][s] == a and a < self.n_added:
                self.f["label"][s] = y
                self.f["complete"][s] = True

    def _valid(self) -> np.ndarray:
        v = np.zeros(self.capacity, bool)
        v[:len(self)] = True
        return v & self.f["complete"] if self.use_trial_reward else v

    def sample(self, primitive: str, latest_success: bool, rng: np.random.Generator) -> int | None:
        """Pick one slot to replay (see module docstring), or None when nothing is replayable."""
        valid = self._valid()
        if not valid.any():
            return None
        cand = valid
        if rng.random() >= P_ALL:
            same = valid & (self.f["prim"] == PRIMITIVES.index(primitive)) & (self.f["success"] != bool(latest_success))
            if same.any():
                cand = same
        idx = np.nonzero(cand)[0]
        surprise = np.abs(self.f["predicted"][idx] - self.f["label"][idx])
        order = idx[np.argsort(surprise, kind="stable")]
        u = rng.power(POWER_A)
        return int(order[int(round(u * (len(order) - 1)))])

    def get(self, slot: int) -> tuple[np.ndarray, np.ndarray, Action, float]:
        """(colour uint8, depth float32, action, label) of one slot."""
        if not 0 <= slot < len(self):
            raise IndexError(f"replay slot {slot} out of range 0..{len(self) - 1}")
        f = self.f
        a = Action(PRIMITIVES[int(f["prim"][slot])], int(f["rot"][slot]), int(f["row"][slot]), int(f["col"][slot]))
        return self.color[slot], self.depth[slot].astype(np.float32), a, float(f["label"][slot])

    def set_predicted(self, slot: int, value: float) -> None:
        self.f["predicted"][slot] = value

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict:
        """Tensors and ints only (loadable with ``torch.load(weights_only=True)``); filled part only.

        The tensors share memory with the buffer (no copy of the images): save them before the
        next ``add``."""
        n = len(self)
        return {"px": self.px, "capacity": self.capacity, "use_trial_reward": self.use_trial_reward,
                "n_added": self.n_added, "color": torch.from_numpy(self.color[:n]),
                "depth": torch.from_numpy(self.depth[:n]),
                **{k: torch.from_numpy(v[:n]) for k, v in self.f.items()}}

    @classmethod
    def from_state_dict(cls, state: dict) -> "ReplayBuffer":
        buf = cls(int(state["px"]), int(state["capacity"]), bool(state["use_trial_reward"]))
        n = state["color"].shape[0]
        buf.color[:n] = state["color"].numpy()
        buf.depth[:n] = state["depth"].numpy()
        for k in buf.f:
            buf.f[k][:n] = state[k].numpy()
        buf.n_added = int(state["n_added"])
        return buf
