"""The original's test protocol (issue 9) and the switches that restore the old behaviour."""
import math
from dataclasses import replace

import numpy as np
import pytest

from ssr.core.config import load_profile
from ssr.core.types import Action
from ssr.harness.trial import trial_seed
from ssr.world import tasks
from ssr.world.env import BlockWorld


@pytest.fixture(scope="module")
def cpu():
    return load_profile("cpu")


def _yaw90(quats: np.ndarray) -> np.ndarray:
    """Yaw of each (x, y, z, w) quaternion modulo the cube's 90-degree symmetry, in [0, pi/2)."""
    x, y, z, w = quats.T
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.mod(yaw, np.pi / 2)


def _circ_spread(a: np.ndarray) -> float:
    """Largest circular gap-complement of angles on the 90-degree circle (0 = all equal)."""
    s = np.sort(a)
    gaps = np.diff(np.concatenate([s, s[:1] + np.pi / 2]))
    return float(np.pi / 2 - gaps.max())


def test_unstack_blocks_get_independent_yaws_over_the_full_range(cpu):
    world = BlockWorld("unstack", cpu)
    spreads, all_yaws = [], []
    for t in range(6):
        world.reset(trial_seed(cpu, "unstack", t))
        yaws = _yaw90(world.block_poses()[:, 3:])
        all_yaws.extend(yaws)
        spreads.append(_circ_spread(yaws))
    assert np.median(spreads) > math.radians(30)             # blocks of one tower disagree
    hist, _ = np.histogram(all_yaws, bins=3, range=(0, np.pi / 2))
    assert hist.min() >= 3                                  # 24 yaws cover the whole 0-90 degree range
    world.close()


def test_shared_tower_yaw_switch_restores_one_yaw_per_tower(cpu):
    prof = replace(cpu, world=replace(cpu.world, unstack_tower_yaw="shared"))
    world = BlockWorld("unstack", prof)
    for t in range(3):
        world.reset(trial_seed(prof, "unstack", t))
        assert _circ_spread(_yaw90(world.block_poses()[:, 3:])) < math.radians(15)
    world.close()


def _touching(poses: np.ndarray) -> bool:
    return bool(np.any(poses[:, 2] > 0.035) or np.any(tasks.tilt_deg(poses[:, 3:]) >= 10))


def test_test_scenes_may_start_with_blocks_touching_and_the_switch_cleans_them(cpu):
    seed = trial_seed(cpu, "row", 6)               # measured: this scene lands with a block leaning
    world = BlockWorld("row", cpu)
    obs = world.reset(seed)
    assert obs.progress < 4 and _touching(world.block_poses())   # kept (redraw rule: test_protocol_original.py)
    clean = BlockWorld("row", replace(cpu, world=replace(cpu.world, clean_test_starts=True)))
    clean.reset(seed)
    assert not _touching(clean.block_poses())
    demo_world = BlockWorld("row", cpu)            # demos keep the clean-start filter
    demo_world.reset(seed, clean=True)
    assert np.allclose(demo_world.block_poses(), clean.block_poses())
    for w in (world, clean, demo_world):
        w.close()


def _idle_grasps(world: BlockWorld, n: int):
    """Grasp the empty far corner n times (the scene never changes) -> the StepResults."""
    out = []
    for _ in range(n):
        res = world.step(Action("grasp", 0, 0, 0))
        out.append(res)
        if res.done:
            break
    return out


def test_do_nothing_policy_ends_with_no_change_after_11_actions(cpu):
    world = BlockWorld("stack", cpu)
    world.reset(trial_seed(cpu, "stack", 0))
    assert world.block_poses()[:, :2].min() > -0.2      # nothing sits in the corner pixel
    steps = _idle_grasps(world, 30)
    assert [s.changed for s in steps] == [False] * 11
    assert [s.no_change_run for s in steps] == list(range(1, 12))
    assert steps[-1].done and steps[-1].end_reason == "no_change" and not steps[-1].success
    world.close()


def test_no_change_limit_null_restores_running_to_the_budget(cpu):
    prof = replace(cpu, world=replace(cpu.world, max_trial_actions=14),
                   eval=replace(cpu.eval, no_change_limit=None))
    world = BlockWorld("stack", prof)
    world.reset(trial_seed(prof, "stack", 0))
    steps = _idle_grasps(world, 30)
    assert len(steps) == 14 and steps[-1].end_reason == "budget"
    world.close()


def test_a_successful_grasp_counts_as_a_change(cpu):
    world = BlockWorld("stack", cpu)
    world.reset(trial_seed(cpu, "stack", 0))
    from ssr.world.demonstrator import Oracle
    oracle = Oracle(world, "default", 0)
    obs = world.observe()
    for _ in range(4):
        a = oracle.act(obs)
        res = world.step(a)
        if res.grasp_success:
            assert res.changed and res.no_change_run == 0
            break
        obs = res.obs
    else:
        pytest.fail("the oracle did not grasp in 4 tries")
    world.close()


def test_bad_switch_values_are_rejected():
    with pytest.raises(ValueError, match="unstack_tower_yaw"):
        load_profile("smoke", {"world": {"unstack_tower_yaw": "random"}})
    with pytest.raises(ValueError, match="no_change_limit"):
        load_profile("smoke", {"eval": {"no_change_limit": -1}})


@pytest.mark.parametrize("task", ["stack", "unstack"])
def test_record_had_reversal_matches_the_analysis_definition(task):
    """A drop of progress is a reversal for every task (an unstack drop is a block put back on the
    tower; a topple is a rise): the record's flag must equal what analysis/loading derives from the
    progress, or every such unstack record prints a "had_reversal disagrees" warning."""
    from analysis.metrics import detect_reversal
    from ssr.harness.trial import had_reversal

    progress = [1, 2, 1, 2, 3]                 # initial progress, then one per action
    assert had_reversal(task, progress) is True
    assert had_reversal(task, progress) == detect_reversal(progress[1:], initial=progress[0])
    assert had_reversal(task, [1, 2, 2, 3]) is False
