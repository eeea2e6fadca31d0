"""Evaluating checkpoints from a path (``method.options.checkpoint``, ``method.options.embedders``)
and checkpoints that must prove what they are: a sidecar's kind, task, seed and profile are
checked against what was asked for, not only its sha256 (a copied file brings its own sidecar)."""
from __future__ import annotations

import json
import shutil
from dataclasses import asdict

import pytest

from conftest import REPO
from ssr.core.checkpoints import CheckpointError
from ssr.core.config import load_profile

pytest.importorskip("torch")
SMOKE = REPO / "checkpoints" / "smoke"


def _copy(name: str, dest_dir, as_name: str | None = None):
    for ext in (".pt", ".json"):
        shutil.copy(SMOKE / f"{name}{ext}", dest_dir / f"{as_name or name}{ext}")
    return dest_dir / f"{as_name or name}.pt"


def test_spot_q_evaluates_a_checkpoint_file_of_the_fold_s_task(tmp_path):
    from ssr.methods import build_method

    prof = load_profile("smoke")
    path = _copy("spotq-row-s0", tmp_path)
    policy = build_method("spot_q", "row", prof, checkpoint=str(path))
    default = build_method("spot_q", "row", prof)
    assert policy.checkpoint_hashes == default.checkpoint_hashes    # the same bytes, the same hash
    with pytest.raises(CheckpointError, match="task=row by its sidecar, but task=stack was asked for"):
        build_method("spot_q", "stack", prof, checkpoint=str(path))
    side = json.loads(path.with_suffix(".json").read_text())
    path.with_suffix(".json").write_text(json.dumps({**side, "sha256": "0" * 64}))
    with pytest.raises(CheckpointError, match="sha256 .* but its sidecar says 000000000000"):
        build_method("spot_q", "row", prof, checkpoint=str(path))
    with pytest.raises(CheckpointError, match="not found"):
        build_method("spot_q", "row", prof, checkpoint=str(tmp_path / "none.pt"))


def test_ssr_embeds_with_checkpoint_files_but_never_the_fold_s_own_policy(tmp_path):
    from ssr.methods import build_method, load_embedders

    prof = load_profile("smoke")
    paths = [str(_copy(f"spotq-{t}-s0", tmp_path)) for t in ("stack", "vertical_square")]
    assert [e.name for e in load_embedders("row", prof, paths=paths)] == ["stack", "vertical_square"]
    policy = build_method("ssr_ccd", "row", prof, embedders=paths)
    assert set(policy.checkpoint_hashes) == {"spotq-stack", "spotq-vertical_square"}
    own = str(_copy("spotq-row-s0", tmp_path))
    with pytest.raises(CheckpointError, match="the fold's own task"):
        load_embedders("row", prof, paths=[paths[0], own])


def test_a_checkpoint_copied_over_another_is_refused(tmp_path):
    """Issue 23 CK3/CK10: seed 1's files as seed 0's, or row's as stack's, each with its own sidecar."""
    from ssr.methods.spotq.policy import load_spotq

    folder = tmp_path / "smoke"            # checkpoint_dir=tmp_path reads <tmp_path>/<profile>/
    folder.mkdir()
    _copy("spotq-row-s1", folder, "spotq-row-s0")
    with pytest.raises(CheckpointError, match="seed=1 by its sidecar, but seed=0 was asked for"):
        load_spotq("row", "smoke", checkpoint_dir=tmp_path, seed=0)
    _copy("spotq-row-s0", folder, "spotq-stack-s0")
    with pytest.raises(CheckpointError, match="task=row by its sidecar, but task=stack was asked for"):
        load_spotq("stack", "smoke", checkpoint_dir=tmp_path, seed=0)
    _copy("spotq-unstack-s0", folder)
    assert load_spotq("unstack", "smoke", checkpoint_dir=tmp_path, seed=0).name == "unstack"


def test_a_profile_s_checkpoints_key_points_every_method_at_its_folder():
    """``profile.checkpoints`` moves where SPOT-Q, SSR, the fine-tuned SSR and TransporterNet look
    (the cpu profile points at checkpoints/retrain/cpu), and no trial's fingerprint sees the key."""
    from ssr.harness.fingerprint import trial_inputs
    from ssr.methods import build_method

    moved = load_profile("smoke", {"checkpoints": "nowhere/smoke"})
    assert moved.checkpoint_folder == "nowhere/smoke" and load_profile("smoke").checkpoint_folder == "smoke"
    for method in ("spot_q", "ssr_ccd", "ssr_ccd_ft", "transporter"):
        with pytest.raises(CheckpointError, match="checkpoints/nowhere/smoke/"):
            build_method(method, "row", moved)
    assert load_profile("cpu").checkpoint_folder == "retrain/cpu"
    assert load_profile("grid96").checkpoint_folder == "grid96"     # a profile built on cpu keeps its own
    common = dict(method="spot_q", options={}, policy_seed=0, env={}, fold="row", trial=0, trial_seed=1,
                  checkpoints={}, demos={})
    same = trial_inputs(profile=asdict(load_profile("smoke")), **common)
    assert trial_inputs(profile=asdict(moved), **common) == same


@pytest.mark.parametrize("bad", ["../cpu", "/abs", "a//b", ""])
def test_a_checkpoints_key_outside_checkpoints_is_refused(bad):
    with pytest.raises(ValueError, match="give a folder under checkpoints/"):
        load_profile("smoke", {"checkpoints": bad})
