"""The ``method.options`` of the See-SPOT-Run methods (``conf/method/ssr_*.yaml``).

Kept free of torch, so the sweep checks them before any job starts.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ssr.core.config import bounded
from ssr.methods.options import MethodOptions, choice

CCD_REFERENCES = ("demo_action", "test_match")
TIE_BREAKS = ("first", "l2cd")
FINETUNED_LAYERS = ("all", "head")   # the values of ssr.methods.spotq.finetune.Layers


@dataclass
class MatchOptions(MethodOptions):
    """How a policy-demo pair is scored (``ssr.methods.see_spot_run.policy.SSRPolicy``)."""

    ccd_reference: str = choice("demo_action", CCD_REFERENCES)  # paper; test_match: the original code's
    smooth_sigma_px: float = bounded(0.0, 0.0, 32.0)   # > 0: Gaussian smoothing of the distance maps
    cache_dir: Optional[str] = None     # on-disk cache of demo ASEs (not in the fingerprint)


@dataclass
class SSROptions(MatchOptions):
    """ssr_ccd and ssr_l2cd."""

    masks: bool = True                  # the test task's SPOT-Q masks on live and demo maps; false: ablation
    tie_break: str = choice("first", TIE_BREAKS)   # exact score ties: first pair, or the smallest L2CD
    embedders: Optional[list[str]] = None   # SPOT-Q checkpoint files to embed with, in pair order (default:
    #                                         the other three tasks' shipped policies at policy_seed)

    def check(self) -> None:
        if self.embedders is not None and not self.embedders:
            raise ValueError("method.options.embedders=[]: give one or more SPOT-Q checkpoint files, or leave it "
                             "out for the other three tasks' shipped policies")


@dataclass
class FinetunedEmbedders(MethodOptions):
    """Which fine-tuned SPOT-Q checkpoints serve as embedding functions (``ssr.methods.spotq.finetune``)."""

    finetune: str = choice("all", FINETUNED_LAYERS)   # all: trunk + head fine-tuned (the original); head: ablation
    checkpoint_dir: Optional[str] = None              # default: the repository's checkpoints/


@dataclass
class SSRFinetunedOptions(MatchOptions, FinetunedEmbedders):
    """ssr_ccd_ft and ssr_l2cd_ft: finetune, checkpoint_dir, then the match options (dataclass
    fields come base last first, so this is the order of their yaml)."""
