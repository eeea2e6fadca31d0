"""Typed configs. Every YAML under conf/ is merged into these dataclasses in OmegaConf struct
mode, so a misspelt key or a wrongly typed value fails loudly instead of being ignored."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from omegaconf import OmegaConf

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
# The task names. Seeds derive from a task's index here (test, demo, training and validation
# scenes), so a new task goes at the end. Each has a ssr.world.tasks.TaskSpec.
TASKS = ("stack", "row", "unstack", "vertical_square")
# The same names in the original code's order, which is the order of SSR's embedding functions
# (ssr.methods.other_tasks); a new task goes at the end of both.
ORIGINAL_TASK_ORDER = ("row", "stack", "unstack", "vertical_square")


@dataclass
class WorldCfg:
    heightmap_px: int = 64          # heightmap side in pixels; resolution = 0.448 m / px
    n_rotations: int = 8            # gripper yaws evenly over 360 degrees
    block_size_m: float = 0.05
    block_mass_kg: float = 0.1
    friction: float = 0.5           # lateral friction of blocks and fingers
    sim_hz: int = 240
    solver_iterations: int = 50
    finger_force_n: float = 40.0
    max_trial_actions: int = 30
    # Test-protocol switches (issue 9). The defaults are the original's protocol; the other values
    # restore this harness's earlier, easier behaviour so its effect can be measured.
    unstack_tower_yaw: str = "independent"  # "independent": each block its own yaw (original);
                                            # "shared": one yaw per tower + 0.05 rad noise (old)
    clean_test_starts: bool = False         # True: redraw until no block rests on/leans against
                                            # another (old; the original filters demos only)
    place_release: str = "original"         # "original": a placed block is let go at its task's
                                            # place_release_m (5 cm stack/vertical_square, 1 cm
                                            # row/unstack); "uniform": 1.2 cm for every task (old)


@dataclass
class SpotQCfg:
    trunk: str = "small"            # "small" or "densenet121"
    trunk_width: int = 32
    densenet_weights: Optional[str] = None  # optional local torchvision weights file; never downloaded
    train_actions: int = 10000
    trial_actions: int = 100        # actions per training trial before a reset
    discount: float = 0.65
    optimizer: str = "sgd"          # "sgd" (paper) or "adam"
    lr: float = 1e-4
    momentum: float = 0.9
    weight_decay: float = 2e-5
    explore_decay: float = 0.9996   # epsilon = max(0.5 * decay^t, 0.01)
    replay_per_action: int = 1
    checkpoint_every_s: float = 180.0
    eval_trials: int = 50
    eval_every_actions: int = 0     # 0: validate only at the end
    eval_dense_from: float = 1.0    # from this fraction of train_actions, validate every half interval
    reload_on_decline: bool = True  # the original's reload rule (ssr.methods.spotq.reload); false = off
    threads: int = 1


@dataclass
class TransporterCfg:
    n_pick_rotations: int = 8
    n_place_rotations: int = 12
    crop_px: int = 32
    width_mult: float = 0.25
    train_steps: int = 2000
    lr: float = 1e-4
    aug_rot_sigma_deg: float = 60.0
    checkpoint_every_s: float = 180.0
    threads: int = 1


@dataclass
class EvalCfg:
    trials: int = 50
    n_demos: int = 2
    seed_base: int = 100000         # test scenes use seed_base + 1000 * fold_index + trial
    demo_seed_base: int = 900000    # demo seeds never overlap test seeds
    val_seed_base: int = 500000     # checkpoint selection seeds, disjoint from both
    no_change_limit: Optional[int] = 10   # end a trial as "no_change" when the no-change count
                                          # exceeds this (original: 10); null = off
    no_change_counts: str = "grasps"      # what advances that count: "grasps" (original: a grasp
                                          # that changed nothing; a place never does), "all" (old)
    redraw_started: bool = False          # True: also redraw a test scene that starts at progress
                                          # > 1 (old); the default redraws only a block outside the
                                          # workspace or a scene already at progress 4


@dataclass
class Profile:
    name: str = "cpu"
    world: WorldCfg = field(default_factory=WorldCfg)
    spotq: SpotQCfg = field(default_factory=SpotQCfg)
    transporter: TransporterCfg = field(default_factory=TransporterCfg)
    eval: EvalCfg = field(default_factory=EvalCfg)


@dataclass
class EnvCfg:
    """Perturbations of the nominal sim. ``shifted`` is a sim-to-real *proxy*, not a real cell."""

    name: str = "sim"
    depth_noise_m: float = 0.0          # std of Gaussian noise on every depth pixel
    depth_dropout: float = 0.0          # fraction of depth pixels set to 0 (missing returns)
    color_gain_spread: float = 0.0      # per-trial lighting gain in [1 - s, 1 + s]
    color_shift: float = 0.0            # per-trial, per-channel additive colour shift (0..255 units, std)
    camera_offset_m: float = 0.0        # per-trial xy offset of the camera (uniform in a disc of this radius)
    friction_spread: float = 0.0        # per-block friction scaled by U[1 - s, 1 + s]
    block_size_spread_m: float = 0.0    # per-block side changed by U[-s, s]


def _load(schema, path: Path, overrides: dict | None = None):
    if not path.exists():
        valid = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ValueError(f"unknown {path.parent.name} {path.stem!r}; valid: {', '.join(valid)}")
    base = OmegaConf.structured(schema)
    OmegaConf.set_struct(base, True)
    cfg = OmegaConf.merge(base, OmegaConf.load(path), overrides or {})
    return OmegaConf.to_object(cfg)


def load_profile(name: str, overrides: dict | None = None) -> Profile:
    """Load ``conf/profile/<name>.yaml`` into a :class:`Profile`; unknown names or keys raise."""
    prof = _load(Profile, CONF_DIR / "profile" / f"{name}.yaml", overrides)
    validate_profile(prof)
    return prof


def load_env(name: str, overrides: dict | None = None) -> EnvCfg:
    return _load(EnvCfg, CONF_DIR / "env" / f"{name}.yaml", overrides)


def validate_profile(prof: Profile) -> None:
    """Reject values the code cannot run with, with a message that says what to change."""
    w = prof.world
    if w.heightmap_px < 16 or w.heightmap_px % 8:
        raise ValueError(f"world.heightmap_px={w.heightmap_px}: must be a multiple of 8 and >= 16")
    if w.n_rotations < 1 or (w.n_rotations % 2 and w.n_rotations != 1):
        raise ValueError(f"world.n_rotations={w.n_rotations}: must be 1 or even (grasps are symmetric mod 180 deg)")
    if not (0.0 < w.friction <= 5.0):
        raise ValueError(f"world.friction={w.friction}: must be in (0, 5]")
    if w.max_trial_actions < 1:
        raise ValueError("world.max_trial_actions must be >= 1")
    if w.unstack_tower_yaw not in ("independent", "shared"):
        raise ValueError(f"world.unstack_tower_yaw={w.unstack_tower_yaw!r}: valid: independent, shared")
    if w.place_release not in ("original", "uniform"):
        raise ValueError(f"world.place_release={w.place_release!r}: valid: original, uniform")
    if not isinstance(prof.eval.redraw_started, bool):
        raise ValueError(f"eval.redraw_started={prof.eval.redraw_started!r}: valid: true, false")
    if prof.eval.no_change_counts not in ("grasps", "all"):
        raise ValueError(f"eval.no_change_counts={prof.eval.no_change_counts!r}: valid: grasps, all")
    if prof.eval.no_change_limit is not None and prof.eval.no_change_limit < 0:
        raise ValueError(f"eval.no_change_limit={prof.eval.no_change_limit}: must be >= 0 or null (off)")
    if prof.spotq.trunk not in ("small", "densenet121"):
        raise ValueError(f"spotq.trunk={prof.spotq.trunk!r}: valid: small, densenet121")
    if not 0.0 <= prof.spotq.eval_dense_from <= 1.0:
        raise ValueError(f"spotq.eval_dense_from={prof.spotq.eval_dense_from}: must be in [0, 1] "
                         "(a fraction of train_actions)")
    if prof.spotq.optimizer not in ("sgd", "adam"):
        raise ValueError(f"spotq.optimizer={prof.spotq.optimizer!r}; valid: sgd, adam")
    if prof.eval.trials < 1 or prof.eval.n_demos < 1:
        raise ValueError("eval.trials and eval.n_demos must be >= 1")


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    return task
