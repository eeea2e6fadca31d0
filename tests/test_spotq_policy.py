"""Loading shipped SPOT-Q checkpoints and the greedy SPOT-Q policy."""
import numpy as np
import pytest
import torch

from ssr.core.checkpoints import CheckpointError, save_checkpoint
from ssr.core.config import load_profile
from ssr.core.types import Observation
from ssr.methods.spotq.masks import action_mask
from ssr.methods.spotq.network import QNetwork
from ssr.methods.spotq.policy import (
    SpotQPolicy,
    checkpoint_path,
    load_spotq,
    load_spotq_file,
    masked_argmax,
    spotq_payload,
)

torch.set_num_threads(1)


def ship(tmp_path, profile_name="smoke", task="stack"):
    torch.manual_seed(0)
    prof = load_profile(profile_name)
    net = QNetwork(prof.world, prof.spotq)
    path = checkpoint_path(task, profile_name, tmp_path)
    meta = save_checkpoint(path, spotq_payload(net, task, prof), {"train_steps": 42, "annotated_actions": 17})
    return net, path, meta


def test_load_roundtrip_and_provenance(tmp_path):
    net, path, meta = ship(tmp_path)
    emb = load_spotq("stack", "smoke", checkpoint_dir=tmp_path)
    assert emb.name == "stack" and emb.sha256 == meta["sha256"]
    assert emb.train_steps == 42 and emb.annotated_actions == 17
    from ssr.core.files import NEW_FILE_MODE  # the checkpoint and its sidecar: readable as open() makes files
    assert {p.stat().st_mode & 0o777 for p in (path, path.with_suffix(".json"))} == {NEW_FILE_MODE}
    rng = np.random.default_rng(0)
    c = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    d = rng.random((32, 32, 3), dtype=np.float32) * 0.1
    torch.testing.assert_close(emb.q_maps(c, d, "grasp"), net.q_maps(c, d, "grasp"))
    e = emb.embed(c, d, "place")
    assert e.shape == (4, 32, 32, 64)
    torch.testing.assert_close(e @ emb.final_weight("place"), emb.q_maps(c, d, "place"), atol=1e-5, rtol=1e-5)


def test_missing_checkpoint_names_the_pretrain_command(tmp_path):
    with pytest.raises(CheckpointError, match=r"python -m ssr\.pretrain task=row profile=smoke"):
        load_spotq("row", "smoke", checkpoint_dir=tmp_path)


def test_sha256_mismatch_refused(tmp_path):
    _, path, _ = ship(tmp_path)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256"):
        load_spotq("stack", "smoke", checkpoint_dir=tmp_path)


def test_checkpoint_for_another_resolution_refused(tmp_path):
    _, path, _ = ship(tmp_path)
    with pytest.raises(CheckpointError, match="32 px / 4 rotations"):
        load_spotq_file(path, expect_world=load_profile("cpu").world)


def test_greedy_policy_acts_inside_the_mask(tmp_path):
    ship(tmp_path)
    emb = load_spotq("stack", "smoke", checkpoint_dir=tmp_path)
    depth = np.zeros((32, 32, 3), np.float32)
    depth[10:14, 20:24] = 0.05
    color = np.full((32, 32, 3), 80, np.uint8)
    obs = Observation(color=color, depth=depth, progress=1, holding=False)
    policy = SpotQPolicy(emb, place_dilation_m=0.0)
    policy.reset({"seed": 1})
    action, decision = policy.act(obs)
    mask = action_mask(obs.height, "grasp", 0.0, 32)
    assert action.primitive == "grasp" and mask[action.row, action.col]
    q = emb.q_maps(color, depth, "grasp")
    assert decision["method"] == "spot_q" and decision["points"][0]["px"] == [action.row, action.col]
    assert decision["q_max"] == pytest.approx(float(q[:, torch.as_tensor(mask)].max()))
    assert decision["q_max"] == pytest.approx(float(q[action.rot, action.row, action.col]))


def test_masked_argmax():
    q = torch.zeros(2, 3, 3)
    q[0, 0, 0] = 5.0
    q[1, 2, 1] = 2.0
    mask = np.ones((3, 3), bool)
    assert masked_argmax(q, mask) == (0, 0, 0, 5.0)
    mask[0, 0] = False
    assert masked_argmax(q, mask) == (1, 2, 1, 2.0)
