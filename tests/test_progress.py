"""Progress observers, transitions and task metadata from hand-placed block poses."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ssr.core.config import ORIGINAL_TASK_ORDER, TASKS
from ssr.world import tasks
from ssr.world.tasks import (
    TASK_SPECS,
    classify_transition,
    is_reversal,
    progress,
    row_size,
    stack_height,
    tilt_deg,
    vertical_square_score,
)

H = tasks.HALF_BLOCK_M  # centre height of a block on the table
S = tasks.BLOCK_SIZE_M


def quat(axis=(0.0, 0.0, 1.0), deg: float = 0.0) -> np.ndarray:
    """Axis-angle -> [qx, qy, qz, qw]."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    half = np.radians(deg) / 2
    return np.r_[a * np.sin(half), np.cos(half)]


def poses(*blocks) -> np.ndarray:
    """Each block is (x, y, z) or (x, y, z, quat); returns (n, 7)."""
    rows = [np.r_[b[:3], b[3] if len(b) > 3 else quat()] for b in blocks]
    return np.array(rows, dtype=float).reshape(-1, 7)


def tower(n: int, x: float = 0.0, y: float = 0.0, yaw_deg: float = 0.0):
    return [(x, y, H + S * k, quat((0, 0, 1), yaw_deg * k)) for k in range(n)]


def table_line(n, start=(0.0, 0.0), step=(0.05, 0.0)):
    return [(start[0] + k * step[0], start[1] + k * step[1], H) for k in range(n)]


FAR = [(-0.15, -0.15, H), (0.15, -0.15, H), (-0.15, 0.15, H), (0.15, 0.15, H)]


# --- stack / unstack -----------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_clean_stacks(n):
    p = poses(*tower(n, yaw_deg=17.0), *FAR[: 4 - n])
    assert stack_height(p) == n
    assert progress("stack", p) == n
    assert progress("unstack", p) == 5 - n


def test_no_blocks_and_held_block():
    empty = np.zeros((0, 7))
    assert progress("stack", empty) == 1 and progress("row", empty) == 1
    assert progress("unstack", empty) == 4 and progress("vertical_square", empty) == 1
    held = (0.0, 0.0, 0.35)  # directly above a 3-stack, in the gripper
    p = poses(*tower(3), held)
    assert stack_height(p) == 3
    assert progress("stack", p) == 3 and progress("unstack", p) == 2
    # Held blocks do not join rows either.
    assert row_size(poses(*table_line(3), (0.15, 0.0, 0.35))) == 3


def test_toppled_stack_on_table():
    # Four blocks knocked over: lying on different faces, side by side on the table.
    lying = [quat((1, 0, 0), 90), quat((0, 1, 0), 90), quat((1, 1, 0), 180), quat((0, 0, 1), 33)]
    p = poses(*[(0.06 * k, 0.01 * k, H, q) for k, q in enumerate(lying)])
    assert stack_height(p) == 1
    assert progress("stack", p) == 1 and progress("unstack", p) == 4


def test_face_resting_block_counts_tilted_block_does_not():
    base = (0.0, 0.0, H)
    on_side = (0.0, 0.0, H + S, quat((1, 0, 0), 90))   # on another face: still stacked
    slight = (0.01, 0.0, H + S, quat((0, 1, 0), 20))   # within TILT_MAX_DEG
    leaning = (0.02, 0.0, H + 0.045, quat((0, 1, 0), 40))  # slid half off, leaning
    assert stack_height(poses(base, on_side)) == 2
    assert stack_height(poses(base, slight)) == 2
    assert stack_height(poses(base, leaning)) == 1
    assert progress("unstack", poses(base, leaning, *FAR[:2])) == 4
    # A tilted block is no base either: nothing on top of it counts.
    assert stack_height(poses((0.0, 0.0, H + 0.008, quat((0, 1, 0), 40)), (0.0, 0.0, H + 0.058))) == 0
    np.testing.assert_allclose(tilt_deg(np.array([quat((1, 0, 0), 90), quat((0, 1, 0), 40)])), [0, 40], atol=1e-6)


def test_off_centre_stack_and_limits():
    staggered = [(0.0, 0.0, H), (0.02, 0.0, H + S), (0.0, 0.0, H + 2 * S), (0.0, 0.02, H + 3 * S)]
    assert progress("stack", poses(*staggered)) == 4
    assert stack_height(poses((0.0, 0.0, H), (0.04, 0.0, H + S))) == 1            # too far in xy
    assert stack_height(poses((0.0, 0.0, H), (0.035, 0.0, H + 0.035))) == 1       # xy > 0.03, 3-D ok
    assert stack_height(poses((0.0, 0.0, H), (0.03, 0.0, H + 0.055))) == 1         # 3-D > 0.06
    assert stack_height(poses((0.0, 0.0, H), (0.0, 0.0, H + 0.02))) == 1           # dz too small
    assert stack_height(poses((0.0, 0.0, H), (0.0, 0.0, H + 0.08))) == 1           # floating gap
    assert stack_height(poses((0.0, 0.0, H + 0.05), (0.0, 0.0, H + 0.10))) == 0    # not on the table


def test_longest_chain_wins():
    p = poses(*tower(2, x=-0.1), *tower(3, x=0.1))
    assert stack_height(p) == 3 and progress("unstack", p) == 2


# --- row -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("step", [(0.06, 0.0), (0.0, 0.06), (0.045, 0.045), (0.06 * np.cos(0.5), 0.06 * np.sin(0.5))])
def test_row_of_four_any_direction(step):
    p = poses(*table_line(4, start=(-0.08, -0.08), step=step))
    rng = np.random.default_rng(0)
    p[:, 3:] = [quat((0, 0, 1), d) for d in rng.uniform(0, 90, 4)]  # yaw does not matter
    assert row_size(p) == 4 and progress("row", p) == 4


def test_row_gaps():
    touching = poses(*table_line(4, step=(0.05, 0.0)))
    assert progress("row", touching) == 4
    split = poses((0.0, 0.0, H), (0.05, 0.0, H), (0.17, 0.0, H), (0.22, 0.0, H))  # 12 cm gap
    assert progress("row", split) == 2
    three_and_far = poses(*table_line(3, step=(0.0, 0.07)), (0.15, 0.15, H))
    assert progress("row", three_and_far) == 3
    overlapping = poses((0.0, 0.0, H), (0.02, 0.0, H))  # centres closer than ROW_GAP_MIN_M
    assert row_size(overlapping) == 1


def test_row_tolerances():
    mixed = poses((0.0, 0.0, H), (0.05, 0.0, H), (0.10, 0.0, H + S), (0.15, 0.0, H + S))
    assert progress("row", mixed) == 2
    # Last block 7 cm off the others' line: even the best-fit line through all four leaves it
    # 2.6 cm away (a 5 cm offset would still pass, at 1.9 cm from the fitted line).
    bent = poses((0.0, 0.0, H), (0.05, 0.0, H), (0.10, 0.0, H), (0.15, 0.07, H))
    assert progress("row", bent) == 3
    wobbly = poses((0.0, 0.0, H), (0.05, 0.01, H), (0.10, -0.01, H), (0.15, 0.0, H))
    assert progress("row", wobbly) == 4
    assert progress("row", poses(*FAR)) == 1
    assert progress("row", poses(*tower(2), *FAR[:2])) == 1  # a stack is no row


# --- vertical square -----------------------------------------------------------------------------
def test_vertical_square_scores():
    assert progress("vertical_square", poses(*tower(2), *tower(2, x=0.055))) == 4
    assert progress("vertical_square", poses(*tower(2), *tower(2, x=0.04, y=0.04))) == 4  # diagonal neighbours
    assert progress("vertical_square", poses(*tower(2), (0.055, 0.0, H), FAR[0])) == 3
    assert progress("vertical_square", poses(*tower(2, x=-0.1), *tower(2, x=0.1))) == 2  # far apart
    assert progress("vertical_square", poses(*tower(2), FAR[0], FAR[1])) == 2
    assert progress("vertical_square", poses((0.0, 0.0, H), (0.06, 0.0, H), FAR[2], FAR[3])) == 2
    assert progress("vertical_square", poses(*FAR)) == 1
    assert progress("vertical_square", poses(*tower(2), (0.055, 0.0, H + 0.3))) == 2  # held block ignored


def test_pyramid_is_not_three():
    pyramid = poses((0.0, 0.0, H), (0.05, 0.0, H), (0.025, 0.0, H + S), FAR[3])
    assert vertical_square_score(pyramid) == 2
    assert stack_height(pyramid) == 2  # the looser stack-task tolerance still calls it a stack


def test_vertical_square_needs_tight_stack():
    offset = poses((0.0, 0.0, H), (0.025, 0.0, H + S), (0.06, 0.0, H), (0.06, 0.0, H + S))
    assert progress("vertical_square", offset) == 3  # only one stack within 2 cm


# --- errors --------------------------------------------------------------------------------------
def test_bad_input():
    with pytest.raises(ValueError, match="valid: stack, row, unstack, vertical_square"):
        progress("stak", poses(*FAR))
    for bad in (np.nan, np.inf):
        p = poses(*FAR)
        p[2, 1] = bad
        with pytest.raises(ValueError, match=r"NaN or inf in block rows \[2\]"):
            progress("stack", p)
    with pytest.raises(ValueError, match=r"shape \(n_blocks, 7\)"):
        progress("row", np.zeros((4, 3)))
    with pytest.raises(ValueError, match="zero quaternion"):
        progress("stack", np.zeros((1, 7)))


# --- transitions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ["stack", "row", "vertical_square"])
def test_transitions_build_tasks(task):
    assert classify_transition(task, 2, 3, "place", True) == "ok"
    assert classify_transition(task, 1, 3, "place", True) == "ok"
    assert classify_transition(task, 3, 3, "grasp", False) == "ok"
    assert classify_transition(task, 3, 2, "grasp", True) == "reversal"
    assert classify_transition(task, 4, 1, "place", False) == "reversal"


def test_transitions_unstack():
    assert classify_transition("unstack", 1, 2, "grasp", True) == "ok"
    assert classify_transition("unstack", 2, 2, "place", True) == "ok"
    assert classify_transition("unstack", 2, 2, "grasp", False) == "ok"
    assert classify_transition("unstack", 2, 1, "place", True) == "reversal"
    assert classify_transition("unstack", 2, 3, "place", True) == "topple"
    assert classify_transition("unstack", 2, 3, "grasp", False) == "topple"
    assert classify_transition("unstack", 1, 3, "grasp", True) == "topple"


def test_transition_errors_and_is_reversal():
    assert is_reversal(3, 2) and not is_reversal(2, 2) and not is_reversal(2, 4)
    with pytest.raises(ValueError, match="valid: grasp, place"):
        classify_transition("stack", 1, 2, "push", True)
    with pytest.raises(ValueError, match="1..4"):
        classify_transition("stack", 0, 2, "grasp", True)
    with pytest.raises(ValueError, match="1..4"):
        is_reversal(2, 5)
    with pytest.raises(ValueError, match="unknown task"):
        classify_transition("pile", 1, 2, "grasp", True)


# --- the registry ----------------------------------------------------------------------------
def test_registry_keys_are_the_task_names():
    assert tuple(TASK_SPECS) == TASKS                     # every task, in the one order of the names
    assert sorted(ORIGINAL_TASK_ORDER) == sorted(TASKS)   # the original's order: the same names


def test_task_specs():
    assert TASK_SPECS["row"].ideal_actions == 4 and TASK_SPECS["stack"].ideal_actions == 6
    assert TASK_SPECS["unstack"].place_dilation_m is None
    assert TASK_SPECS["vertical_square"].place_dilation_m == pytest.approx(0.05)
    assert all(TASK_SPECS[t].name == t for t in TASKS)
    assert {t: (s.advances_on, s.start) for t, s in TASK_SPECS.items()} == {
        "stack": ("place", "scatter"), "row": ("place", "scatter"), "unstack": ("grasp", "tower"),
        "vertical_square": ("place", "scatter")}
    assert TASK_SPECS["vertical_square"].variants == ("rows_first", "stacks_first")
    with pytest.raises(dataclasses.FrozenInstanceError):
        TASK_SPECS["row"].ideal_actions = 3  # type: ignore[misc]
    with pytest.raises(ValueError, match="advances_on='push'; valid: grasp, place"):
        dataclasses.replace(TASK_SPECS["row"], advances_on="push")
    with pytest.raises(ValueError, match="start='pile'; valid: scatter, tower"):
        dataclasses.replace(TASK_SPECS["row"], start="pile")
