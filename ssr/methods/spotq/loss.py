"""The SPOT-Q loss of one labelled action (``docs/original_protocol.md`` §5), shared by
pretraining (``SpotQTrainer.backprop``) and fine-tuning (``finetune.finetune_step``).

loss = Huber(Q[row, col], label) + [masked_zero_term and the argmax of the UNMASKED Q map lies
outside ``mask``] x Huber(Q[argmax], 0), Huber with beta 1 (``F.smooth_l1_loss``); Q is the
(px, px) map of the executed rotation and primitive.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

HUBER_BETA = 1.0


def spotq_loss(q_map: torch.Tensor, row: int, col: int, label: float, mask: np.ndarray,
               masked_zero_term: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss, Q[row, col]) of one action, both 0-d tensors carrying gradients.

    q_map: (px, px) Q map of the executed rotation (from ``QNetwork.forward_rotation``);
    row, col: the executed pixel; label: its target y; mask: (px, px) bool, the actions the
    SPOT-Q mask allows (``masks.action_mask``)."""
    pred = q_map[row, col]
    loss = F.smooth_l1_loss(pred, torch.tensor(float(label), device=pred.device), beta=HUBER_BETA)
    r, c = divmod(int(q_map.detach().argmax()), q_map.shape[-1])
    if masked_zero_term and not mask[r, c]:
        loss = loss + F.smooth_l1_loss(q_map[r, c], torch.zeros((), device=pred.device), beta=HUBER_BETA)
    return loss, pred
