"""TransporterNet as a benchmark policy: pick-then-place as two primitive actions.

On a "grasp" observation the policy computes the pick (argmax of the attention map) and the place
conditioned on it (argmax of the transport map) from that one observation, returns the grasp and
remembers the place. On the following "place" observation it returns the remembered place, as
TransporterNet plans both from the pre-grasp scene. If no place is remembered (a trial that starts
holding something, or a policy reset between the two), it recomputes pick and place from the current
observation and returns that place; the decision record says so with place_source="recomputed".
z is the world's job (it lowers to a safe height from the heightmap).
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import torch

from ssr.core.checkpoints import CheckpointError, load_checkpoint
from ssr.core.config import Profile, check_task, load_profile
from ssr.core.types import Action, Observation
from ssr.methods.transporter.layout import checkpoint_path
from ssr.methods.transporter.network import FORMAT, TransporterModel, preprocess


def train_command(fold: str, profile_name: str, seed: int = 0) -> str:
    return f"python -m baselines.transporter.train fold={fold} profile={profile_name} seed={int(seed)}"


def load_model(path: str | os.PathLike, make_cmd: str | None = None,
               expect: dict | None = None) -> tuple[TransporterModel, dict]:
    """Checkpoint file -> (model in eval mode, sidecar). sha256-verified by ssr.core.checkpoints,
    which also checks the sidecar's fields against ``expect`` (e.g. fold, seed, profile)."""
    payload, sidecar = load_checkpoint(path, make_cmd=make_cmd, expect=expect)
    if payload.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a TransporterNet checkpoint (format={payload.get('format')!r}, "
                              f"expected {FORMAT!r})")
    model = TransporterModel.from_config(payload["model_config"])
    model.load_state_dict(payload["state_dict"])
    return model.eval(), sidecar


class TransporterPolicy:
    """source: a checkpoint path or a TransporterModel; profile: the Profile the trials run with."""

    name = "transporter"

    def __init__(self, source: str | os.PathLike | TransporterModel, profile: Profile, *,
                 make_cmd: str | None = None, sidecar: dict | None = None, expect: dict | None = None):
        if isinstance(source, TransporterModel):
            self.model, self.sidecar = source.eval(), dict(sidecar or {})
        else:
            self.model, self.sidecar = load_model(source, make_cmd, expect)
        cfg, w = self.model.config, profile.world
        if (cfg["px"], cfg["n_world_rot"]) != (w.heightmap_px, w.n_rotations):
            raise CheckpointError(
                f"TransporterNet was built for heightmap_px={cfg['px']}, n_rotations={cfg['n_world_rot']} but profile "
                f"{profile.name!r} has {w.heightmap_px}, {w.n_rotations}; train one for this profile"
                + (f" with: {make_cmd}" if make_cmd else ""))
        self.profile = profile
        self._memory: dict | None = None   # the plan made at the last grasp, until its place is returned
        self._trial: dict = {}

    @property
    def train_steps(self) -> int:
        return int(self.sidecar.get("train_steps", 0))

    @property
    def annotated_actions(self) -> int:
        return int(self.sidecar.get("annotated_actions", 0))

    @property
    def checkpoint_hashes(self) -> dict[str, str]:
        """The model file's sha256 from its sidecar (none for a model made in memory)."""
        return {self.name: self.sidecar["sha256"]} if self.sidecar.get("sha256") else {}

    @property
    def demo_hashes(self) -> dict[str, str]:
        return {}   # trained on the demos; at test time it sees only observations

    def reset(self, trial_info: dict | None = None) -> None:
        """Start a trial: forget any remembered place."""
        self._memory, self._trial = None, dict(trial_info or {})

    def _plan(self, obs: Observation) -> dict:
        px = self.profile.world.heightmap_px
        if obs.color.shape != (px, px, 3) or obs.depth.shape != (px, px, 3):
            raise ValueError(f"observation color {obs.color.shape} / depth {obs.depth.shape}; expected ({px}, {px}, 3)")
        with torch.no_grad():
            return self.model.predict(preprocess(obs.color, obs.height))

    def act(self, obs: Observation) -> tuple[Action, dict]:
        """-> (Action, decision record). See the module docstring for the grasp/place protocol."""
        t0 = time.perf_counter()
        R, px = self.profile.world.n_rotations, self.profile.world.heightmap_px
        if obs.primitive == "grasp":
            plan, source = self._plan(obs), "planned"
            self._memory, chosen = plan, plan["pick"]
        elif self._memory is not None:
            plan, source = self._memory, "remembered"
            self._memory, chosen = None, plan["place"]
        else:
            plan, source = self._plan(obs), "recomputed"
            chosen = plan["place"]
        action = Action(obs.primitive, int(chosen["rot"]), int(chosen["row"]), int(chosen["col"])).validate(R, px)
        keys = ("rot", "row", "col", "score")
        decision = {
            "method": self.name, "primitive": obs.primitive, "place_source": source,
            "pick": {k: plan["pick"][k] for k in keys}, "place": {k: plan["place"][k] for k in keys},
            "points": [{"px": [plan["pick"]["row"], plan["pick"]["col"]], "label": "pick",
                        "score": plan["pick"]["score"]},
                       {"px": [plan["place"]["row"], plan["place"]["col"]], "label": "place",
                        "score": plan["place"]["score"]}],
            "time_s": round(time.perf_counter() - t0, 4),
        }
        return action, decision


def build_transporter(fold: str, profile: Profile | str, *, env=None, checkpoint: str | os.PathLike | None = None,
                      seed: int = 0) -> TransporterPolicy:
    """The method builder: loads ``checkpoints/<profile.checkpoint_folder>/transporter-<fold>-s<seed>.pt``
    (or ``checkpoint``).

    env is accepted for the registry's uniform call and unused (TransporterNet just sees observations)."""
    check_task(fold)
    profile = load_profile(profile) if isinstance(profile, str) else profile
    cmd = train_command(fold, profile.name, seed)
    path = Path(checkpoint) if checkpoint is not None else \
        checkpoint_path(fold, profile.name, seed, folder=profile.checkpoint_folder)
    # sidecars before "kind" skip that check; a shipped checkpoint was trained on the default demos,
    # so one trained on a demo set (its sidecar names the set) is refused under the shipped name
    expect = {"kind": "transporter", "fold": fold, "profile": profile.name,
              **({"seed": int(seed), "demo_set": None} if checkpoint is None else {})}
    return TransporterPolicy(path, profile, make_cmd=cmd, expect=expect)
