"""Trained SPOT-Q models as embedding functions (SSR's E_m) and as the greedy SPOT-Q policy.

- ``SpotQEmbedder``: a QNetwork plus its provenance (name = the task it was trained on, sha256,
  train_steps, annotated_actions); ``embed`` gives the ASEs, ``q_maps`` the Q values.
- ``load_spotq(task, profile_name)``: ``checkpoints/<profile>/spotq-<task>-s<seed>.pt`` (sha256-checked,
  ``torch.load(weights_only=True)``), made by ``python -m ssr.pretrain task=<task> profile=<profile>``.
- ``SpotQPolicy``: greedy masked argmax over all rotations (the test-task ceiling method).
- ``evaluate_greedy``: greedy trial success on given seeds (checkpoint selection uses validation
  seeds, never test seeds).
"""
from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch

from ssr.core.checkpoints import REPO, CheckpointError, load_checkpoint
from ssr.core.config import Profile, SpotQCfg, WorldCfg, check_task, load_profile
from ssr.core.types import Action, Observation
from ssr.methods.spotq.masks import action_mask
from ssr.methods.spotq.network import QNetwork

CHECKPOINT_DIR = REPO / "checkpoints"
FORMAT_VERSION = 1


def checkpoint_path(task: str, profile_name: str, checkpoint_dir: str | Path | None = None, seed: int = 0,
                    folder: str | None = None) -> Path:
    """``<checkpoint_dir>/<folder>/spotq-<task>-s<seed>.pt`` (checkpoint_dir defaults to the repo's).

    seed: the training seed (``python -m ssr.pretrain seed=k``); the sweep's ``policy_seed``.
    folder: the profile's ``checkpoint_folder`` (``Profile.checkpoints``; default its name)."""
    if int(seed) < 0:
        raise ValueError(f"seed={seed}: training seeds are >= 0")
    name = f"spotq-{check_task(task)}-s{int(seed)}.pt"
    return Path(checkpoint_dir or CHECKPOINT_DIR) / (folder or profile_name) / name


def pretrain_command(task: str, profile_name: str, seed: int = 0) -> str:
    return f"python -m ssr.pretrain task={task} profile={profile_name} seed={int(seed)}"


def masked_argmax(q_maps: torch.Tensor, mask: np.ndarray) -> tuple[int, int, int, float]:
    """(R, px, px) Q maps and a (px, px) bool mask -> (rot, row, col, q) of the best allowed action."""
    q = q_maps.detach().float().cpu()
    m = torch.as_tensor(np.asarray(mask, bool))
    if m.shape != q.shape[-2:] or not bool(m.any()):
        raise ValueError(f"mask must be a non-empty {tuple(q.shape[-2:])} bool array; got {tuple(m.shape)}")
    flat = int(torch.where(m.expand_as(q), q, torch.tensor(float("-inf"))).argmax())
    px = q.shape[-1]
    rot, rem = divmod(flat, px * px)
    row, col = divmod(rem, px)
    return rot, row, col, float(q[rot, row, col])


class SpotQEmbedder:
    """A SPOT-Q network used as an embedding function.

    name: the task the network was trained on. sha256/train_steps/annotated_actions: from the
    checkpoint sidecar (None/0 for an in-memory network). Arrays: colour (px, px, 3) uint8,
    depth (px, px, 3) metres; outputs are CPU float32 tensors.
    """

    def __init__(self, net: QNetwork, name: str, sha256: str | None = None, train_steps: int = 0,
                 annotated_actions: int = 0, sidecar: dict | None = None):
        self.net = net.eval()
        self.name = name
        self.sha256 = sha256
        self.train_steps = int(train_steps)
        self.annotated_actions = int(annotated_actions)
        self.sidecar = dict(sidecar or {})
        self.n_rotations, self.px = net.n_rotations, net.px

    def embed(self, color: np.ndarray, depth: np.ndarray, primitive: str) -> torch.Tensor:
        """(R, px, px, 64) ASEs (post-BN-ReLU input of the final 1x1 conv)."""
        return self.net.embed(color, depth, primitive).cpu()

    def q_maps(self, color: np.ndarray, depth: np.ndarray, primitive: str) -> torch.Tensor:
        """(R, px, px) Q values."""
        return self.net.q_maps(color, depth, primitive).cpu()

    def final_weight(self, primitive: str) -> torch.Tensor:
        """(64,) final-layer weights: q_maps == embed @ final_weight."""
        return self.net.final_weight(primitive).cpu()


def spotq_hashes(embedders: Iterable[SpotQEmbedder]) -> dict[str, str | None]:
    """``{"spotq-<name>": sha256}``: the names under which a policy lists its SPOT-Q networks
    (``ssr.methods.protocol.Policy.checkpoint_hashes``)."""
    return {f"spotq-{e.name}": e.sha256 for e in embedders}


def _cfg(cls, values: dict):
    names = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in values.items() if k in names})


def load_spotq_file(path: str | Path, make_cmd: str | None = None, expect_world: WorldCfg | None = None,
                    device: str = "cpu", expect: dict | None = None) -> SpotQEmbedder:
    """Load one SPOT-Q checkpoint (sha256-verified against its sidecar, weights_only=True).

    expect_world: if given, the checkpoint's heightmap_px and n_rotations must match it.
    expect: sidecar fields it must have (``ssr.core.checkpoints.check_identity``); its "task" is
    also checked against the task stored in the weights file."""
    payload, meta = load_checkpoint(path, make_cmd=make_cmd, expect=expect)
    if expect and "task" in expect and payload.get("task") is not None and str(payload["task"]) != expect["task"]:
        raise CheckpointError(f"checkpoint {path} holds a {payload['task']} policy, but {expect['task']} was asked for")
    try:
        world = _cfg(WorldCfg, payload["world"])
        spotq = _cfg(SpotQCfg, {**payload["spotq"], "densenet_weights": None})  # the state dict has the weights
        state, task = payload["state_dict"], str(payload["task"])
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path} is not a SPOT-Q checkpoint (missing {e})") from e
    if expect_world is not None and (world.heightmap_px, world.n_rotations) != (expect_world.heightmap_px,
                                                                                expect_world.n_rotations):
        hint = f" Re-create it with: {make_cmd}" if make_cmd else ""
        raise CheckpointError(
            f"checkpoint {path} was trained for {world.heightmap_px} px / {world.n_rotations} rotations "
            f"but the profile uses {expect_world.heightmap_px} px / {expect_world.n_rotations} rotations.{hint}")
    net = QNetwork(world, spotq)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(f"checkpoint {path} does not match the SPOT-Q network ({e})") from e
    # channels_last: measured 10-25 % faster convolutions on one CPU core (python -m ssr.bench spotq)
    return SpotQEmbedder(net.to(device, memory_format=torch.channels_last), task, meta.get("sha256"),
                         meta.get("train_steps", 0), meta.get("annotated_actions", 0), meta)


def load_spotq(task: str, profile_name: str, checkpoint_dir: str | Path | None = None,
               device: str = "cpu", seed: int = 0, world: WorldCfg | None = None,
               folder: str | None = None) -> SpotQEmbedder:
    """The shipped SPOT-Q model of ``task`` for profile ``profile_name`` and training seed ``seed``.

    world: the grid the policy will see (default: the named profile's; pass the run's own when its
    profile overrides heightmap_px or n_rotations); folder: the run's ``profile.checkpoint_folder``
    (default ``profile_name``). Raises CheckpointError naming
    ``python -m ssr.pretrain task=<task> profile=<profile> seed=<k>`` when the file is missing, and
    refusing a file whose sha256 differs from its sidecar or whose grid differs from ``world``."""
    world = world or load_profile(profile_name).world
    return load_spotq_file(checkpoint_path(task, profile_name, checkpoint_dir, seed, folder),
                           pretrain_command(task, profile_name, seed), expect_world=world, device=device,
                           expect={"kind": "spotq", "task": task, "seed": int(seed), "profile": profile_name})


def spotq_payload(net: QNetwork, task: str, profile: Profile, state_dict: dict | None = None) -> dict:
    """What a shipped SPOT-Q checkpoint holds (tensors and plain values only)."""
    return {"format": FORMAT_VERSION, "task": task, "profile": profile.name,
            "world": asdict(profile.world), "spotq": asdict(profile.spotq),
            "state_dict": state_dict if state_dict is not None else net.state_dict()}


class SpotQPolicy:
    """Greedy SPOT-Q policy: the masked argmax of the embedder's Q maps for ``obs.primitive``.

    place_dilation_m: the task's place-mask dilation (None = no place mask). Its costs are the
    embedder's: the network was trained on the test task itself."""

    method = "spot_q"

    def __init__(self, embedder: SpotQEmbedder, place_dilation_m: float | None):
        self.embedder = embedder
        self.place_dilation_m = place_dilation_m
        self.trial_info: dict = {}

    @property
    def train_steps(self) -> int:
        return self.embedder.train_steps

    @property
    def annotated_actions(self) -> int:
        return self.embedder.annotated_actions

    @property
    def checkpoint_hashes(self) -> dict[str, str | None]:
        return spotq_hashes([self.embedder])

    @property
    def demo_hashes(self) -> dict[str, str]:
        return {}

    @classmethod
    def from_checkpoint(cls, task: str, profile_name: str, checkpoint_dir: str | Path | None = None,
                        seed: int = 0) -> "SpotQPolicy":
        """The shipped policy of ``task`` with that task's place mask (the SPOT-Q ceiling method)."""
        from ssr.world.tasks import TASK_SPECS
        return cls(load_spotq(task, profile_name, checkpoint_dir, seed=seed), TASK_SPECS[task].place_dilation_m)

    def reset(self, trial_info: dict) -> None:
        self.trial_info = dict(trial_info)

    def act(self, obs: Observation) -> tuple[Action, dict]:
        q = self.embedder.q_maps(obs.color, obs.depth, obs.primitive)
        mask = action_mask(obs.height, obs.primitive, self.place_dilation_m, self.embedder.px)
        rot, row, col, value = masked_argmax(q, mask)
        decision = {"method": self.method, "policy": self.embedder.name, "q_max": value, "rot": rot,
                    "points": [{"px": [row, col], "label": "argmax", "score": value}]}
        return Action(obs.primitive, rot, row, col), decision


def evaluate_greedy(policy: SpotQPolicy, world, seeds: list[int],
                    on_trial: Callable[[int, bool, int], None] | None = None) -> dict:
    """Run one greedy trial per seed on ``world`` (a BlockWorld); the world ends each trial.

    Returns {"success_rate", "n", "successes", "actions"}; on_trial(seed, success, n_actions)
    is called after each trial."""
    successes = actions = 0
    for seed in seeds:
        obs = world.reset(seed)
        policy.reset({"seed": seed})
        n = 0
        while True:
            action, _ = policy.act(obs)
            res = world.step(action)
            n += 1
            obs = res.obs
            if res.done:
                break
        successes += bool(res.success)
        actions += n
        if on_trial:
            on_trial(seed, bool(res.success), n)
    return {"success_rate": successes / max(1, len(seeds)), "n": len(seeds), "successes": successes,
            "actions": actions}
