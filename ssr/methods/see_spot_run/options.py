"""The ``method.options`` of the See-SPOT-Run methods (``conf/method/ssr_*.yaml``).

Kept free of torch, so the sweep checks them before any job starts.

The original-code switches (``docs/original_code.md``) are resolved per policy by
:func:`original_code_settings`: ``original_code=true`` sets every handicap the original's test
loop had in the mode at hand; a key it sets may stay at its default (the bundle overrides it) or
hold the bundle's own value, anything else is refused (:func:`check_original_code`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ssr.core.config import bounded
from ssr.core.geometry import resolution
from ssr.methods.options import MethodOptions, choice

CCD_REFERENCES = ("demo_action", "test_match")
DEMO_HISTORIES = ("real", "copies")
REMATCH_ROTATIONS = ("all", "demo_action")
TIE_BREAKS = ("first", "l2cd")
FINETUNED_LAYERS = ("all", "head")   # the values of ssr.methods.spotq.finetune.Layers
ORIGINAL_SIGMA_M = 3 * 0.002         # the original CCD's Gaussian: 3 px on its 2 mm heightmap
DROPPED_GRASP_TASK = "unstack"       # the policy whose grasp ASE the original's CCD path never stored


def check_original_code(original_code: bool, smooth_sigma_px: float) -> None:
    """ValueError (one line) for a combination of the original-code switches that cannot run."""
    if original_code and smooth_sigma_px != 0.0:
        raise ValueError(f"method.options.original_code=true sets smooth_sigma_px itself (the original's 3 px at "
                         f"2 mm in this profile's pixels for CCD, none for L2CD), so smooth_sigma_px="
                         f"{smooth_sigma_px} conflicts with it; leave smooth_sigma_px at 0, or drop original_code")


def original_sigma_px(px: int) -> float:
    """The original CCD's smoothing (sigma 6 mm) in pixels of a ``px`` heightmap (0.857 at 64 px)."""
    return ORIGINAL_SIGMA_M / resolution(px)


def original_code_settings(mode: str, px: int, *, original_code: bool, ccd_reference: str, smooth_sigma_px: float,
                           demo_history: str, drop_unstack_grasp: bool, rematch_rotations: str = "all") -> dict:
    """The effective ``ccd_reference``, ``smooth_sigma_px``, ``demo_history``,
    ``drop_unstack_grasp`` and ``rematch_rotations`` of a policy in ``mode`` ("ccd" or "l2cd") on a
    ``px`` heightmap.

    ``original_code``: CCD gets the test-match reference, the original's smoothing, copied demo
    history, no unstack grasp ASE and the re-match searched at the demo action's rotation only;
    L2CD (the original's L2 path: no smoothing, no re-match, the unstack grasp ASE present) gets
    only the copied demo history. ``drop_unstack_grasp`` and ``rematch_rotations`` are no-ops in L2CD.
    """
    if original_code:
        demo_history = "copies"
        if mode == "ccd":
            ccd_reference, smooth_sigma_px, drop_unstack_grasp = "test_match", original_sigma_px(px), True
            rematch_rotations = "demo_action"
    ccd = mode == "ccd"
    return {"ccd_reference": ccd_reference, "smooth_sigma_px": float(smooth_sigma_px), "demo_history": demo_history,
            "drop_unstack_grasp": bool(drop_unstack_grasp) and ccd,
            "rematch_rotations": rematch_rotations if ccd else "all"}


@dataclass
class MatchOptions(MethodOptions):
    """How a policy-demo pair is scored (``ssr.methods.see_spot_run.policy.SSRPolicy``)."""

    ccd_reference: str = choice("demo_action", CCD_REFERENCES)  # paper; test_match: the original code's
    smooth_sigma_px: float = bounded(0.0, 0.0, 32.0)   # > 0: Gaussian smoothing of the distance maps
    cache_dir: Optional[str] = None     # on-disk cache of demo ASEs (not in the fingerprint)
    demo_set: Optional[str] = None      # a named demo set (python -m ssr.demos ... set=NAME); None: the default demos
    # The original code's handicaps (docs/original_code.md); each off by default, original_code=true sets them.
    original_code: bool = False
    demo_history: str = choice("real", DEMO_HISTORIES)   # copies: demo depth-history channels = the current frame
    drop_unstack_grasp: bool = False    # CCD: the unstack policy is never chosen for a grasp (L2CD: no-op)
    rematch_rotations: str = choice("all", REMATCH_ROTATIONS)   # demo_action: CCD re-match at a_d's rotation only

    def check(self) -> None:
        check_original_code(self.original_code, self.smooth_sigma_px)


@dataclass
class SSROptions(MatchOptions):
    """ssr_ccd and ssr_l2cd."""

    masks: bool = True                  # the test task's SPOT-Q masks on live and demo maps; false: ablation
    tie_break: str = choice("first", TIE_BREAKS)   # exact score ties: first pair, or the smallest L2CD
    embedders: Optional[list[str]] = None   # SPOT-Q checkpoint files to embed with, in pair order (default:
    #                                         the other three tasks' shipped policies at policy_seed)

    def check(self) -> None:
        super().check()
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
