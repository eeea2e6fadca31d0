"""Demos: the shipped sets load, vary, never reuse test seeds; save/load round trip; clicking."""
import numpy as np
import pytest

from ssr.core.config import TASKS, load_profile
from ssr.core.geometry import world_to_pixel
from ssr.demos import ClickRecorder
from ssr.harness.trial import trial_seed
from ssr.records.demos import DemoError, load_demo, load_demos, save_demo


@pytest.mark.parametrize("profile", ["cpu", "smoke"])
def test_shipped_demos_are_clean_and_varied(profile):
    prof = load_profile(profile)
    for task in TASKS:
        demos = load_demos(task, profile, 2)
        for d in demos:
            assert [s.action.primitive for s in d.steps] == ["grasp", "place"] * 3
            assert d.steps[0].progress_before == 1 and max(s.progress_after for s in d.steps) == 4
            assert d.steps[0].color.shape == (prof.world.heightmap_px,) * 2 + (3,)
            assert d.steps[0].depth.shape == (prof.world.heightmap_px,) * 2 + (3,)
        assert demos[0].seed != demos[1].seed
        assert demos[0].steps[0].action != demos[1].steps[0].action   # different blocks / positions
        test_seeds = {trial_seed(prof, f, t) for f in TASKS for t in range(1000)}
        assert not {d.seed for d in demos} & test_seeds
    vs = load_demos("vertical_square", profile, 2)
    assert {d.variant for d in vs} == {"rows_first", "stacks_first"}


def test_depth_history_is_real_history():
    d = load_demos("stack", "cpu", 1)[0]
    assert np.array_equal(d.steps[2].depth[..., 1], d.steps[1].depth[..., 0])
    assert np.array_equal(d.steps[0].depth[..., 2], d.steps[0].depth[..., 0])  # first frame repeated


def test_step_at_names_what_is_missing():
    d = load_demos("row", "cpu", 1)[0]
    assert d.step_at(2, "place").action.primitive == "place"
    with pytest.raises(DemoError, match="no grasp step at progress 4; its grasp steps cover progress \\[1, 2, 3\\]"):
        d.step_at(4, "grasp")


def test_missing_demo_names_the_command(tmp_path):
    with pytest.raises(DemoError, match="python -m ssr.demos task=row n=2 profile=cpu"):
        load_demos("row", "cpu", 2, root=tmp_path)


def test_click_recorder_with_synthetic_clicks(tmp_path):
    prof = load_profile("cpu")
    rec = ClickRecorder("stack", prof, seed=prof.eval.demo_seed_base + 999)
    world = rec.world
    for _ in range(3):   # a person clicks a block, then the top of block 0
        poses = world.block_poses()
        free = [i for i in range(1, 4) if poses[i, 2] < 0.04 and i != world.gripper.held]
        r, c = world_to_pixel(*poses[free[0], :2], world.px)
        assert rec.click(int(r), int(c)).grasp_success
        r, c = world_to_pixel(*world.block_poses()[0, :2], world.px)
        rec.click(int(r), int(c))
    assert rec.done and len(rec.demo.steps) == 6
    assert [s.action.primitive for s in rec.demo.steps] == ["grasp", "place"] * 3
    path = save_demo(rec.demo, tmp_path / "clicked.mcap", prof)
    back = load_demo(path)
    assert back.source == "clicked" and [s.action for s in back.steps] == [s.action for s in rec.demo.steps]
    assert np.array_equal(back.steps[3].color, rec.demo.steps[3].color)
    with pytest.raises(DemoError, match="complete"):
        rec.click(0, 0)
