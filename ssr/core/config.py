"""Typed configs. Every YAML under conf/ is merged into these dataclasses in OmegaConf struct
mode, so a misspelt key or a wrongly typed value fails loudly instead of being ignored."""
from __future__ import annotations

import re
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Optional

from omegaconf import OmegaConf

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
# The task names. Seeds derive from a task's index here (test, demo, training and validation
# scenes), so a new task goes at the end. Each has a ssr.world.tasks.TaskSpec.
TASKS = ("stack", "row", "unstack", "vertical_square")
# The same names in the original code's order, which is the order of SSR's embedding functions
# (ssr.methods.other_tasks); a new task goes at the end of both.
ORIGINAL_TASK_ORDER = ("row", "stack", "unstack", "vertical_square")
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")   # profile and env names: one safe path part


def bounded(default, lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False):
    """A numeric config field with its valid range, checked by :func:`check_ranges` (None: unbounded
    on that side; ``*_open``: the bound itself is excluded). A None value is not checked."""
    return field(default=default, metadata={"range": (lo, hi, lo_open, hi_open)})


def check_ranges(cfg, prefix: str = "") -> None:
    """ValueError, naming the key and its range, for the first field of the dataclass ``cfg`` (and
    of its dataclass fields) outside the range :func:`bounded` gave it."""
    for f in fields(cfg):
        value = getattr(cfg, f.name)
        if is_dataclass(value):
            check_ranges(value, f"{prefix}{f.name}.")
            continue
        if "range" not in f.metadata or value is None:
            continue
        lo, hi, lo_open, hi_open = f.metadata["range"]
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and (value >= hi if hi_open else value > hi)
        if below or above or value != value:   # NaN is in no range
            left = "" if lo is None else f"{'>' if lo_open else '>='} {lo:g}"
            right = "" if hi is None else f"{'<' if hi_open else '<='} {hi:g}"
            raise ValueError(f"{prefix}{f.name}={value}: must be {' and '.join(x for x in (left, right) if x)}")


@dataclass
class WorldCfg:
    heightmap_px: int = bounded(64, 16, 512)  # heightmap side in pixels; resolution = 0.448 m / px
    n_rotations: int = bounded(8, 1, 64)  # gripper yaws evenly over 360 degrees
    block_size_m: float = bounded(0.05, 0.01, 0.2)
    block_mass_kg: float = bounded(0.1, 0.0, 10.0, lo_open=True)
    friction: float = bounded(0.5, 0.0, 5.0, lo_open=True)  # lateral friction of blocks and fingers
    sim_hz: int = bounded(240, 60, 2000)
    solver_iterations: int = bounded(50, 1, 1000)
    finger_force_n: float = bounded(40.0, 0.0, 1000.0, lo_open=True)
    max_trial_actions: int = bounded(30, 1, 1000)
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
    trunk_width: int = bounded(32, 1, 1024)
    densenet_weights: Optional[str] = None  # optional local torchvision weights file; never downloaded
    train_actions: int = bounded(10000, 1, 10_000_000)
    trial_actions: int = bounded(100, 1, 10_000)  # actions per training trial before a reset
    discount: float = bounded(0.65, 0.0, 1.0, hi_open=True)
    optimizer: str = "sgd"          # "sgd" (paper) or "adam"
    lr: float = bounded(1e-4, 0.0, 1.0, lo_open=True)
    momentum: float = bounded(0.9, 0.0, 1.0, hi_open=True)
    weight_decay: float = bounded(2e-5, 0.0, 1.0)
    explore_decay: float = bounded(0.9996, 0.0, 1.0, lo_open=True)  # epsilon = max(0.5 * decay^t, 0.01)
    replay_per_action: int = bounded(1, 0, 100)
    checkpoint_every_s: float = bounded(180.0, 0.0)
    eval_trials: int = bounded(50, 1, 1000)
    eval_every_actions: int = bounded(0, 0)  # 0: validate only at the end
    eval_dense_from: float = 1.0    # from this fraction of train_actions, validate every half interval
    reload_on_decline: bool = True  # the original's reload rule (ssr.methods.spotq.reload); false = off
    threads: int = bounded(1, 0, 256)


@dataclass
class TransporterCfg:
    n_pick_rotations: int = bounded(8, 1, 64)
    n_place_rotations: int = bounded(12, 1, 64)
    crop_px: int = bounded(32, 8, 256)
    width_mult: float = bounded(0.25, 0.0, 4.0, lo_open=True)
    train_steps: int = bounded(2000, 1, 10_000_000)
    lr: float = bounded(1e-4, 0.0, 1.0, lo_open=True)
    aug_rot_sigma_deg: float = bounded(60.0, 0.0, 360.0)
    checkpoint_every_s: float = bounded(180.0, 0.0)
    threads: int = bounded(1, 0, 256)


@dataclass
class EvalCfg:
    trials: int = bounded(50, 1, 1000)
    n_demos: int = bounded(2, 1, 100)
    seed_base: int = bounded(100000, 0, 2**31 - 1)  # test scenes use seed_base + 1000 * fold_index + trial
    demo_seed_base: int = bounded(900000, 0, 2**31 - 1)  # demo seeds never overlap test seeds
    val_seed_base: int = bounded(500000, 0, 2**31 - 1)  # checkpoint selection seeds, disjoint from both
    no_change_limit: Optional[int] = bounded(10, 0)  # end a trial as "no_change" when the no-change count
                                          # exceeds this (original: 10); null = off
    no_change_counts: str = "grasps"      # what advances that count: "grasps" (original: a grasp
                                          # that changed nothing; a place never does), "all" (old)
    redraw_started: bool = False          # True: also redraw a test scene that starts at progress
                                          # > 1 (old); the default redraws only a block outside the
                                          # workspace or a scene already at progress 4


@dataclass
class Profile:
    name: str = "cpu"
    # The folder under checkpoints/ that holds this profile's trained models (null: its name). A
    # pointer, not a move: swapping a profile's models this way adds no binary diff to the repository.
    # Not part of a trial's fingerprint (the models' sha256s are).
    checkpoints: Optional[str] = None
    world: WorldCfg = field(default_factory=WorldCfg)
    spotq: SpotQCfg = field(default_factory=SpotQCfg)
    transporter: TransporterCfg = field(default_factory=TransporterCfg)
    eval: EvalCfg = field(default_factory=EvalCfg)

    @property
    def checkpoint_folder(self) -> str:
        """``checkpoints/<this>/`` holds the profile's SPOT-Q, fine-tuned and TransporterNet models."""
        return self.checkpoints or self.name


@dataclass
class EnvCfg:
    """Perturbations of the nominal sim. ``shifted`` is a sim-to-real *proxy*, not a real cell."""

    name: str = "sim"
    depth_noise_m: float = bounded(0.0, 0.0, 0.1)  # std of Gaussian noise on every depth pixel
    depth_dropout: float = bounded(0.0, 0.0, 1.0)  # fraction of depth pixels set to 0 (missing returns)
    color_gain_spread: float = bounded(0.0, 0.0, 1.0)  # per-trial lighting gain in [1 - s, 1 + s]
    color_shift: float = bounded(0.0, 0.0, 255.0)  # per-trial, per-channel additive colour shift (0..255 units, std)
    # per-trial xy offset of the camera (uniform in a disc of this radius)
    camera_offset_m: float = bounded(0.0, 0.0, 0.1)
    friction_spread: float = bounded(0.0, 0.0, 1.0, hi_open=True)  # per-block friction scaled by U[1 - s, 1 + s]
    block_size_spread_m: float = bounded(0.0, 0.0, 0.02, hi_open=True)  # per-block side changed by U[-s, s]


def _group_file(path: Path, seen: tuple[Path, ...] = ()) -> Any:
    """A group config file with its ``defaults`` list applied as Hydra composes it within one
    group: each listed config of the same folder first (recursively), then the file itself
    (``_self_``, last when not listed), so ``profile=grid96`` and ``load_profile("grid96")`` agree."""
    if not path.exists():
        valid = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ValueError(f"unknown {path.parent.name} {path.stem!r}; valid: {', '.join(valid)}")
    if path in seen:
        raise ValueError(f"{path}: its defaults list includes itself ({' -> '.join(p.stem for p in (*seen, path))})")
    own = OmegaConf.load(path)
    defaults = list(own.pop("defaults", None) or [])
    if "_self_" not in defaults:
        defaults.append("_self_")
    parts = []
    for entry in defaults:
        if entry == "_self_":
            parts.append(own)
        elif isinstance(entry, str):
            parts.append(_group_file(path.parent / f"{entry}.yaml", (*seen, path)))
        else:
            raise ValueError(f"{path}: defaults may list configs of its own folder by name only, got {entry!r}")
    return OmegaConf.merge(*parts)


def _load(schema, path: Path, overrides: dict | None = None):
    base = OmegaConf.structured(schema)
    OmegaConf.set_struct(base, True)
    cfg = OmegaConf.merge(base, _group_file(path), overrides or {})
    return OmegaConf.to_object(cfg)


def load_profile(name: str, overrides: dict | None = None) -> Profile:
    """Load ``conf/profile/<name>.yaml`` into a :class:`Profile`; unknown names or keys raise."""
    prof = _load(Profile, CONF_DIR / "profile" / f"{name}.yaml", overrides)
    validate_profile(prof)
    return prof


def checkpoint_folder_of(name: str) -> str:
    """The folder under checkpoints/ of profile ``name``'s models: its yaml's ``checkpoints``, else the
    name itself (also for a name without a yaml, e.g. a profile folder of a test)."""
    if not (CONF_DIR / "profile" / f"{name}.yaml").is_file():
        return name
    return load_profile(name).checkpoint_folder


def load_env(name: str, overrides: dict | None = None) -> EnvCfg:
    env = _load(EnvCfg, CONF_DIR / "env" / f"{name}.yaml", overrides)
    validate_env(env)
    return env


def validate_env(env: EnvCfg) -> None:
    """Reject perturbations outside their ranges and names that are not one safe path part (the
    env's records go to ``.../s<k>/<env.name>/``)."""
    check_ranges(env, "env.")
    if not NAME_PATTERN.match(env.name):
        raise ValueError(f"env.name={env.name!r}: give a plain name (letters, digits, _ . -), e.g. shifted")


def validate_profile(prof: Profile) -> None:
    """Reject values the code cannot run with, with a message that says what to change."""
    if not NAME_PATTERN.match(prof.name):
        raise ValueError(f"name={prof.name!r}: give a plain name (letters, digits, _ . -), e.g. cpu")
    if prof.checkpoints is not None and not all(NAME_PATTERN.match(part) for part in prof.checkpoints.split("/")):
        raise ValueError(f"checkpoints={prof.checkpoints!r}: give a folder under checkpoints/ as plain names "
                         "joined by / (letters, digits, _ . -), e.g. retrain/cpu, or null for the profile's name")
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
    check_ranges(prof)   # after the checks above, whose messages say more


def check_task(task: str) -> str:
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; valid: {', '.join(TASKS)}")
    return task
