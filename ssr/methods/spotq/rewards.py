"""SPOT rewards and labels (``docs/original_protocol.md`` §5): progress reward, two-step
Bellman label with the SPOT-Q masked bootstrap, and the SPOT trial reward.

Rewards are in "progress units": a successful action is worth (base reward 1) x (task progress
1..4 after the action), so a perfect 4-block stack earns [1, 2, 2, 3, 3, 4].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ssr.core.geometry import PRIMITIVES
from ssr.world.change import CHANGE_FRACTION, CHANGE_MAX_M, CHANGE_MIN_M, change_detected  # noqa: F401 (re-export)
from ssr.world.tasks import TASK_SPECS, classify_transition

BASE_REWARD = {"grasp": 1.0, "place": 1.0}


@dataclass(frozen=True)
class Outcome:
    """How one action went, from the progress observer.

    reward: SPOT progress reward (0 on failure or reversal).
    success: the action's success flag (grasp: the grasp held a block; place: the place made
        progress, for unstack: did not topple and did not lose progress). Used by replay.
    reversal: progress dropped, or (unstack) the stack toppled; ends a training trial.
    """

    reward: float
    success: bool
    reversal: bool


def action_outcome(task: str, primitive: str, progress_before: int, progress_after: int,
                   grasp_success: bool | None, world_reversal: bool = False) -> Outcome:
    """SPOT progress reward and success flag of one action.

    grasp: reward = progress_after if the grasp succeeded, else 0.
    place: reward = progress_after if the place advanced progress (unstack: no topple and
        progress not decreased), else 0.
    A reversal (any drop of progress, an unstack topple, or ``world_reversal``) gives 0.
    """
    if primitive not in PRIMITIVES:
        raise ValueError(f"unknown primitive {primitive!r}; valid: {', '.join(PRIMITIVES)}")
    grasped = bool(grasp_success)
    kind = classify_transition(task, progress_before, progress_after, primitive, grasped)
    reversal = bool(world_reversal) or kind != "ok"
    if primitive == "grasp":
        success = grasped
    elif TASK_SPECS[task].advances_on == "grasp":   # a place succeeds when it loses nothing (unstack)
        success = progress_after >= progress_before
    else:
        success = progress_after > progress_before
    success = success and not reversal
    reward = BASE_REWARD[primitive] * progress_after if success else 0.0
    return Outcome(float(reward), bool(success), reversal)


def masked_max(q_maps: torch.Tensor | np.ndarray, mask: np.ndarray) -> float:
    """Max of (R, px, px) Q maps over the allowed (px, px) pixels of every rotation."""
    q = torch.as_tensor(q_maps)
    m = torch.as_tensor(np.asarray(mask, bool), device=q.device)
    if m.shape != q.shape[-2:]:
        raise ValueError(f"mask {tuple(m.shape)} does not match Q maps {tuple(q.shape)}")
    if not bool(m.any()):
        raise ValueError("mask allows no action (action_mask never returns an empty mask)")
    return float(q[:, m].max())


def two_step_label(reward: float, next_q_max: float | None, gamma: float, changed: bool,
                   success: bool, terminal: bool = False) -> float:
    """y = r + gamma * max(masked next Q of the next primitive).

    The future term is 0 when the action failed and nothing changed in the scene (the next state
    is the same state), and when ``terminal`` (a reversal ended the trial: its label is r = 0).
    next_q_max may be None only when the future term is 0.
    """
    if terminal or (not changed and not success):
        return float(reward)
    if next_q_max is None:
        raise ValueError("next_q_max is needed unless the future term is 0")
    return float(reward + gamma * next_q_max)


def trial_rewards(rewards: list[float], gamma: float) -> list[float]:
    """SPOT trial reward: walk backwards from the last action with R_future = r_T / gamma;
    R_t = r_t + gamma * R_future if r_t > 0, else 0 (which stops the propagation).

    rewards: per-action progress rewards of one trial, in order. Returns the same length.
    Example: [1, 2, 2, 3, 3, 4] with gamma 0.65 -> the last action gets 2 r_T = 8.
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"discount gamma={gamma} must be in (0, 1]")
    out = [0.0] * len(rewards)
    if not rewards:
        return out
    future = rewards[-1] / gamma
    for t in range(len(rewards) - 1, -1, -1):
        r = float(rewards[t])
        future = r + gamma * future if r > 0 else 0.0
        out[t] = future
    return out
