"""Where TransporterNet runs and checkpoints live (torch-free: the training CLI's checks and its
Ctrl-C summary name these paths without loading the model code).

    <run_root>/<profile>/<fold>/s<seed>/resume.pt
    <checkpoint_root>/<profile's checkpoint folder>/transporter-<fold>-s<seed>.pt   (+ its JSON sidecar)

A run on a named demo set moves each root to ``<root>/sets/<demo_set>/``
(``ssr.records.demos.demo_set_root``), so the shipped checkpoints are never touched.
"""
from __future__ import annotations

import os
from pathlib import Path

from ssr.core.provenance import REPO

CHECKPOINT_ROOT = REPO / "checkpoints"
RUN_ROOT = REPO / "runs" / "transporter"


def set_root(root: str | os.PathLike, demo_set: str | None) -> Path:
    """``root`` itself, or its folder for ``demo_set``."""
    if demo_set is None:
        return Path(root)
    from ssr.records.demos import demo_set_root  # late: the default paths need no demo code

    return demo_set_root(demo_set, Path(root))


def checkpoint_path(fold: str, profile_name: str, seed: int = 0, checkpoint_root: str | os.PathLike = CHECKPOINT_ROOT,
                    demo_set: str | None = None, folder: str | None = None) -> Path:
    """The shipped checkpoint of one fold and training seed (folder: the profile's
    ``checkpoint_folder``, default ``profile_name``)."""
    return set_root(checkpoint_root, demo_set) / (folder or profile_name) / f"transporter-{fold}-s{int(seed)}.pt"


def fold_paths(fold: str, profile_name: str, seed: int, run_root: str | os.PathLike = RUN_ROOT,
               checkpoint_root: str | os.PathLike = CHECKPOINT_ROOT, demo_set: str | None = None,
               folder: str | None = None) -> tuple[Path, Path]:
    """(run dir that holds ``resume.pt``, checkpoint file) of one fold and seed; the checkpoint is in
    the profile's ``checkpoint_folder`` (default ``profile_name``)."""
    run_dir = set_root(run_root, demo_set) / profile_name / fold / f"s{int(seed)}"
    return run_dir, checkpoint_path(fold, profile_name, seed, checkpoint_root, demo_set, folder)
