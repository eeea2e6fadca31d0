"""The task registry: one ``TaskSpec`` per task, with its progress observer (pure numpy; no
simulator import).

Progress is an integer 1..4 computed from block poses alone, following the SSR-era observers
of the original code (docs/original_protocol.md). Poses are ``(n_blocks, 7)`` rows
``[x, y, z, qx, qy, qz, qw]`` of 5 cm cube centres in the world frame (metres, table top at
z = 0, so a block resting on the table has z ~ 0.025). Blocks whose centre is above
``AIR_Z_M`` are held by the gripper and ignored; ``n_blocks`` may be fewer than 4.

Reversals and topples (``classify_transition``) follow the situation-removal rules of §4.

``TASK_SPECS`` (keyed by the names in ``ssr.core.config.TASKS``, in that order) holds what
differs between tasks: the metadata of ``conf/task/<name>.yaml`` and the behaviour chosen by
task (observer, the primitive that advances progress, the initial scene, demonstrator variants).
The demonstrator's per-task scripts are ``ssr.world.demonstrator.SCRIPTS``.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Callable, Optional

import numpy as np
from omegaconf import OmegaConf

from ssr.core.config import CONF_DIR, TASKS, check_task
from ssr.core.geometry import PRIMITIVES

# --- geometry of the blocks -------------------------------------------------------------------
BLOCK_SIZE_M = 0.05                 # cube side; matches WorldCfg.block_size_m
HALF_BLOCK_M = BLOCK_SIZE_M / 2     # centre height of a block resting on the table
AIR_Z_M = 0.25                      # centre above this: held (the gripper lifts to >= 0.3 m)
TABLE_Z_TOL_M = 0.01                # |z - HALF_BLOCK_M| <= this: resting on the table
TILT_MAX_DEG = 25.0                 # a face normal within this of world up: resting on a face

# --- stacks (original check_stack: horiz_thresh / 2, z step >= 0.03, 3-D distance <= 0.06) ---
STACK_XY_TOL_M = 0.03               # xy distance between consecutive blocks of a stack
STACK_DZ_MIN_M = 0.03               # upper block centre at least this above the lower one
STACK_DZ_MAX_M = 0.075              # ... and at most this (kept from the spec; the 3-D limit
                                    # below already implies dz <= 0.06)
STACK_DIST_MAX_M = 0.06             # 3-D centre distance between consecutive blocks

# --- rows (original check_row / check_separation, SSR-era values) ----------------------------
ROW_LATERAL_TOL_M = 0.02            # distance of each centre from the fitted line
ROW_Z_TOL_M = 0.02                  # distance of each centre from the subset's median z
ROW_GAP_MIN_M = 0.025               # consecutive centre-to-centre gap along the line, lower bound
ROW_GAP_MAX_M = 0.10                # ... upper bound (HEAD's 0.02 would reject touching blocks)

# --- vertical square (original vertical_square_partial_success) ------------------------------
SQUARE_STACK_XY_TOL_M = 0.02        # tighter than STACK_XY_TOL_M so a 2-1 pyramid is no stack

MIN_PROGRESS, MAX_PROGRESS = 1, 4
TRANSITIONS = ("ok", "reversal", "topple")
STARTS = ("scatter", "tower")


@dataclass(frozen=True)
class TaskSpec:
    """Everything that differs between tasks; ``TASK_SPECS[name]``.

    From the code:
    observer: ``(n_blocks, 7)`` poses (metres, quaternions) -> progress 1..4.
    advances_on: the primitive whose success raises progress by one: "place" (a block put in
        place: stack, row, vertical_square) or "grasp" (a block taken off the tower: unstack).
        In a "grasp" task any other rise means the tower toppled (``classify_transition``).
    start: the initial scene (``ssr.world.env``): "scatter" (blocks dropped at random; the trial
        may start at progress 1..3) or "tower" (a 4-block tower, rebuilt until it stands at
        progress 1; the demos' no-block-on-another filter cannot apply).
    variants: the demonstrator's variants (``ssr.world.demonstrator``); demos cycle through them.

    From ``conf/task/<name>.yaml``:
    ideal_actions: actions of a perfect trial (action-efficiency denominator).
    place_dilation_m: SPOT-Q place-mask dilation in metres; None means no place mask.
    place_release_m: height (m) of a placed block's bottom above the surface under it when the
        gripper lets go, under ``world.place_release=original`` (docs/original_protocol.md).
    """

    name: str
    observer: Callable[[np.ndarray], int]
    advances_on: str
    start: str
    variants: tuple[str, ...]
    ideal_actions: int
    place_dilation_m: float | None
    place_release_m: float

    def __post_init__(self):
        if self.advances_on not in PRIMITIVES:
            raise ValueError(f"task {self.name}: advances_on={self.advances_on!r}; valid: {', '.join(PRIMITIVES)}")
        if self.start not in STARTS:
            raise ValueError(f"task {self.name}: start={self.start!r}; valid: {', '.join(STARTS)}")
        if not self.variants:
            raise ValueError(f"task {self.name}: give the demonstrator at least one variant")


# mutable twin of the yaml part of TaskSpec so OmegaConf can merge into it in struct mode (and ssr.pretrain's task
# group)
@dataclass
class TaskCfg:
    name: str = "???"
    ideal_actions: int = 6
    place_dilation_m: Optional[float] = None
    place_release_m: float = 0.01   # every task file sets it (load_task_metadata checks)


def load_task_metadata(task: str) -> dict:
    """Read ``conf/task/<task>.yaml`` into the yaml fields of :class:`TaskSpec` (``name`` left
    out); a misspelt key, wrong type or bad value raises."""
    check_task(task)
    path = CONF_DIR / "task" / f"{task}.yaml"
    if not path.exists():
        raise ValueError(f"missing task config {path}; every task in {TASKS} needs one")
    base = OmegaConf.structured(TaskCfg)
    OmegaConf.set_struct(base, True)
    given = OmegaConf.load(path)
    if "place_release_m" not in given:
        raise ValueError(f"{path}: missing place_release_m (the placed block's release height in metres)")
    info = OmegaConf.to_container(OmegaConf.merge(base, given), throw_on_missing=True)
    if info["name"] != task:
        raise ValueError(f"{path}: name={info['name']!r} but the file is for task {task!r}")
    if info["ideal_actions"] < 1:
        raise ValueError(f"{path}: ideal_actions={info['ideal_actions']} must be >= 1")
    if info["place_dilation_m"] is not None and info["place_dilation_m"] < 0:
        raise ValueError(f"{path}: place_dilation_m={info['place_dilation_m']} must be >= 0 or null")
    if not 0.0 <= info["place_release_m"] <= 0.1:
        raise ValueError(f"{path}: place_release_m={info['place_release_m']} must be in 0..0.1 m")
    del info["name"]
    return info


# --- pose handling ---------------------------------------------------------------------------
def _check_poses(poses: np.ndarray) -> np.ndarray:
    """Validate ``(n, 7)`` poses and return the rows not in the air, as float64."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 7:
        raise ValueError(f"poses must have shape (n_blocks, 7) as [x, y, z, qx, qy, qz, qw]; got {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = sorted(set(np.nonzero(~np.isfinite(p))[0].tolist()))
        raise ValueError(f"poses contain NaN or inf in block rows {bad}; the simulation state is invalid")
    if np.any(np.linalg.norm(p[:, 3:], axis=1) < 1e-9):
        raise ValueError("poses contain a zero quaternion; expected unit [qx, qy, qz, qw]")
    return p[p[:, 2] <= AIR_Z_M]


def tilt_deg(quats: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions [qx, qy, qz, qw] -> (n,) degrees between world up and the nearest
    of the cube's six face normals (0 when the cube rests squarely on any face)."""
    q = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    x, y, z, w = q.T
    # Third row of the rotation matrix: world-z component of the local x, y, z axes.
    up = np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
    return np.degrees(np.arccos(np.clip(np.abs(up).max(axis=1), -1.0, 1.0)))


def _upright(p: np.ndarray) -> np.ndarray:
    """(n,) True where a block rests on a face (not strongly tilted)."""
    return tilt_deg(p[:, 3:]) <= TILT_MAX_DEG


def _on_table(p: np.ndarray) -> np.ndarray:
    """(n,) True where a block rests squarely on the table."""
    return (np.abs(p[:, 2] - HALF_BLOCK_M) <= TABLE_Z_TOL_M) & _upright(p)


def _supports(lower: np.ndarray, upper: np.ndarray, xy_tol: float) -> bool:
    """True when block ``upper`` (a (7,) pose) sits on block ``lower`` within a stack."""
    dz = upper[2] - lower[2]
    return (
        np.linalg.norm(upper[:2] - lower[:2]) <= xy_tol
        and STACK_DZ_MIN_M <= dz <= STACK_DZ_MAX_M
        and np.linalg.norm(upper[:3] - lower[:3]) <= STACK_DIST_MAX_M
    )


# --- observers -------------------------------------------------------------------------------
def stack_height(poses: np.ndarray) -> int:
    """Longest chain b1..bk with b1 on the table and each block resting on the previous one.

    poses: (n, 7). Held and strongly tilted blocks are not part of any stack. Returns the raw
    chain length 0..n (0 only when no block rests on the table); not clipped to 1..4.
    """
    p = _check_poses(poses)
    p = p[_upright(p)]
    p = p[np.argsort(p[:, 2], kind="stable")]  # supports are strictly lower (dz >= 0.03)
    height = np.where(_on_table(p), 1, 0)
    for j in range(len(p)):
        for i in range(j):
            if height[i] and _supports(p[i], p[j], STACK_XY_TOL_M):
                height[j] = max(height[j], height[i] + 1)
    return int(height.max(initial=0))


def _is_row(p: np.ndarray) -> bool:
    """True when the (k, 7) blocks form one row: total-least-squares line through their xy,
    lateral and median-z tolerances, and consecutive gaps along the line in range."""
    if len(p) < 2:
        return len(p) == 1
    if np.any(np.abs(p[:, 2] - np.median(p[:, 2])) > ROW_Z_TOL_M):
        return False
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    along, lateral = xy @ vt[0], xy @ np.array([-vt[0, 1], vt[0, 0]])
    if np.any(np.abs(lateral) > ROW_LATERAL_TOL_M):
        return False
    gaps = np.diff(np.sort(along))
    return bool(np.all((gaps >= ROW_GAP_MIN_M) & (gaps <= ROW_GAP_MAX_M)))


def row_size(poses: np.ndarray) -> int:
    """Size of the largest subset of (non-held) blocks forming a valid row in any direction.

    poses: (n, 7). Returns 0 with no blocks, 1 for a single block, up to n; not clipped.
    """
    p = _check_poses(poses)
    for k in range(len(p), 1, -1):
        if any(_is_row(p[list(c)]) for c in combinations(range(len(p)), k)):
            return k
    return min(len(p), 1)


def vertical_square_score(poses: np.ndarray) -> int:
    """2x2 vertical square progress 1..4 (two side-by-side 2-block stacks = 4).

    poses: (n, 7). Scores: two stacks whose bottoms form a row 4; one stack whose bottom forms
    a row with another table-level block 3; any stack 2; a row pair of table-level blocks 2;
    else 1. Stacks use the tight SQUARE_STACK_XY_TOL_M so a 2-1 pyramid is not a stack.
    """
    p = _check_poses(poses)
    p = p[_upright(p)]
    table = np.nonzero(_on_table(p))[0]
    stacks = [(b, t) for b in table for t in range(len(p)) if _supports(p[b], p[t], SQUARE_STACK_XY_TOL_M)]
    score = 2 if stacks else 1
    for (b1, t1), (b2, t2) in combinations(stacks, 2):
        if len({b1, t1, b2, t2}) == 4 and _is_row(p[[b1, b2]]):
            return 4
    for b, t in stacks:
        if any(c not in (b, t) and _is_row(p[[b, c]]) for c in table):
            score = 3
    if score == 1 and any(_is_row(p[[a, c]]) for a, c in combinations(table, 2)):
        score = 2
    return score


def _clip(value: int) -> int:
    return int(min(max(value, MIN_PROGRESS), MAX_PROGRESS))


def stack_progress(poses: np.ndarray) -> int:
    """stack: the stack height, clipped to 1..4. poses: (n, 7)."""
    return _clip(stack_height(poses))


def row_progress(poses: np.ndarray) -> int:
    """row: the largest row, clipped to 1..4. poses: (n, 7)."""
    return _clip(row_size(poses))


def unstack_progress(poses: np.ndarray) -> int:
    """unstack: 5 - stack height (a full 4-block tower 1, every block on the table 4). poses: (n, 7)."""
    return _clip(MAX_PROGRESS + 1 - _clip(stack_height(poses)))


def progress(task: str, poses: np.ndarray) -> int:
    """Task progress 1..4 from block poses: the task's ``TaskSpec.observer``.

    task: one of ``ssr.core.config.TASKS``. poses: (n_blocks, 7) [x, y, z, qx, qy, qz, qw] in metres.
    Raises ValueError on an unknown task or non-finite / misshapen poses.
    """
    return TASK_SPECS[check_task(task)].observer(poses)


def _check_progress(name: str, value: int) -> int:
    if isinstance(value, bool) or int(value) != value or not MIN_PROGRESS <= value <= MAX_PROGRESS:
        raise ValueError(f"{name}={value!r}: progress must be an integer in {MIN_PROGRESS}..{MAX_PROGRESS}")
    return int(value)


def is_reversal(prev_progress: int, new_progress: int) -> bool:
    """True on any drop of progress from one action to the next."""
    return _check_progress("new_progress", new_progress) < _check_progress("prev_progress", prev_progress)


def classify_transition(task: str, prev_progress: int, new_progress: int, primitive: str,
                        action_success: bool) -> str:
    """Classify one action's effect on progress as "ok", "reversal" or "topple".

    Any drop is a "reversal". Where progress advances on grasps (unstack: it rises as blocks
    come off the stack) a rise on a place, a rise on a failed grasp, or a rise of more than 1 on
    a grasp means the stack was knocked over: "topple" (the trial fails).
    """
    check_task(task)
    if primitive not in PRIMITIVES:
        raise ValueError(f"unknown primitive {primitive!r}; valid: {', '.join(PRIMITIVES)}")
    if is_reversal(prev_progress, new_progress):
        return "reversal"
    rise = int(new_progress) - int(prev_progress)
    if TASK_SPECS[task].advances_on == "grasp" and rise > 0:
        if primitive == "place" or not action_success or rise > 1:
            return "topple"
    return "ok"


# --- the registry ----------------------------------------------------------------------------
def _spec(name: str, observer: Callable[[np.ndarray], int], advances_on: str = "place", start: str = "scatter",
          variants: tuple[str, ...] = ("default",)) -> TaskSpec:
    return TaskSpec(name, observer, advances_on, start, variants, **load_task_metadata(name))


TASK_SPECS: dict[str, TaskSpec] = {s.name: s for s in (
    _spec("stack", stack_progress),
    _spec("row", row_progress),
    _spec("unstack", unstack_progress, advances_on="grasp", start="tower"),
    _spec("vertical_square", vertical_square_score, variants=("rows_first", "stacks_first")),
)}
