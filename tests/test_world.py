"""World contracts: heightmap geometry, grasps by friction, determinism, the oracle, the shifted proxy."""
import numpy as np
import pytest

from ssr.core.config import TASKS, load_env, load_profile
from ssr.core.geometry import face_yaw, nearest_rotation, pixel_to_world, world_to_pixel
from ssr.core.types import Action
from ssr.world.demonstrator import SCRIPTS, Oracle
from ssr.world.env import BlockWorld
from ssr.world.tasks import TASK_SPECS


@pytest.fixture(scope="module")
def cpu():
    return load_profile("cpu")


def _park_all(world, keep):
    """Move every block except those in ``keep`` (a dict index -> pose) to the workspace corners."""
    corners = [(-0.19, -0.19), (0.19, -0.19), (-0.19, 0.19), (0.19, 0.19)]
    for i in range(4):
        pos, orn = keep.get(i, ((*corners[i], 0.025), (0, 0, 0, 1)))
        world.scene.set_block_pose(i, pos, orn)
    world.scene.settle(1.0)
    world.history.clear()
    world._obs = world._render()
    world.progress = world.current_progress()


@pytest.mark.parametrize("profile", ["cpu", "grid96", "grid64r16", "grid48"])   # the grid study's profiles too
def test_heightmap_geometry_block_at_known_position(profile):
    world = BlockWorld("stack", load_profile(profile))
    world.reset(0)
    x, y = 0.061, -0.083
    _park_all(world, {0: ((x, y, 0.025), (0, 0, 0, 1)), 1: ((x, y, 0.075), (0, 0, 0, 1))})
    h = world.observe().height
    x, y = world.block_poses()[1, :2]                       # where the top block actually rests
    r, c = world_to_pixel(x, y, world.px)
    assert abs(h[r, c] - 0.10) < 0.002                       # two blocks: 10 cm, within 2 mm
    rows, cols = np.nonzero(np.abs(h - 0.10) < 0.002)
    x_lo, y_lo = pixel_to_world(rows.min(), cols.min(), world.px)
    x_hi, y_hi = pixel_to_world(rows.max(), cols.max(), world.px)
    res = 0.448 / world.px
    for lo, hi, centre in ((x_lo, x_hi, x), (y_lo, y_hi, y)):  # edges within one pixel of the block
        assert abs(lo - (centre - 0.025)) <= res and abs(hi - (centre + 0.025)) <= res
    for n in (rows.max() - rows.min() + 1, cols.max() - cols.min() + 1):   # the 5 cm top face: 0.05 / res pixels
        assert abs(n - 0.05 / res) <= 1.5
    assert np.all(h[h < 0.01] < 0.002)                       # the table reads as zero height
    color = world.observe().color
    assert color[r, c, 2] > color[r, c, 0]                   # block 1 (blue) is on top


def test_depth_channels_are_history(cpu):
    world = BlockWorld("stack", cpu)
    obs = world.reset(3)
    assert obs.depth.shape == (world.px, world.px, 3) and obs.depth.dtype == np.float32
    assert np.array_equal(obs.depth[..., 0], obs.depth[..., 2])  # first frames repeat the initial one
    oracle = Oracle(world, "default", 3)
    res = world.step(oracle.act(obs))
    assert np.array_equal(res.obs.depth[..., 1], obs.depth[..., 0])
    assert not np.array_equal(res.obs.depth[..., 0], obs.depth[..., 0])  # the grasped block is gone


def _grasp_lone_block(world, dx, dy, rot_offset):
    yaw = 0.3
    world.reset(1)
    quat = world.scene.p.getQuaternionFromEuler([0, 0, yaw])
    _park_all(world, {0: ((0.0, 0.0, 0.025), quat)})
    rot = (nearest_rotation(face_yaw(quat), world.n_rot) + rot_offset) % world.n_rot
    r, c = world_to_pixel(dx, dy, world.px)
    return world.step(Action("grasp", rot, int(r), int(c)))


def test_grasp_centred_holds_by_friction(cpu):
    world = BlockWorld("stack", cpu)
    res = _grasp_lone_block(world, 0.0, 0.0, 0)
    assert res.grasp_success and res.obs.holding
    held = world.block_poses()[world.gripper.held]
    assert held[2] > 0.25                                     # lifted and carried out of view
    # no constraint welds the block: the only constraints are the base drive and the jaw gear
    assert world.scene.p.getNumConstraints() == 2


def test_grasp_far_off_centre_fails(cpu):
    world = BlockWorld("stack", cpu)
    res = _grasp_lone_block(world, 0.06, 0.0, 0)              # 6 cm off: the jaws close on air
    assert not res.grasp_success and not res.obs.holding


def test_grasp_can_slip_with_low_friction(cpu):
    slippery = load_profile("cpu", {"world": {"friction": 0.02}})
    world = BlockWorld("stack", slippery)
    res = _grasp_lone_block(world, 0.0, 0.0, 0)
    assert not res.grasp_success                              # mu = 0.02 cannot lift 100 g at 40 N


def test_place_with_nothing_held_is_a_recorded_failure(cpu):
    world = BlockWorld("row", cpu)
    world.reset(2)
    res = world.step(Action("place", 0, 10, 10))
    assert res.place_success is False and not res.done and world.n_actions == 1


def test_invalid_action_index_names_the_range(cpu):
    world = BlockWorld("row", cpu)
    world.reset(2)
    with pytest.raises(ValueError, match=r"row=64: valid range is 0..63"):
        world.step(Action("grasp", 0, 64, 3))
    with pytest.raises(ValueError, match="valid: grasp, place"):
        world.step(Action("push", 0, 1, 3))


def test_unknown_task_and_profile_values():
    with pytest.raises(ValueError, match="valid: stack, row, unstack, vertical_square"):
        BlockWorld("stak", load_profile("smoke"))
    with pytest.raises(ValueError, match="unknown profile 'gpu'"):
        load_profile("gpu")
    with pytest.raises(ValueError, match="heightmap_px"):
        load_profile("cpu", {"world": {"heightmap_px": 30}})


def test_determinism_same_seed_same_scene_and_outcome(cpu):
    def run():
        world = BlockWorld("vertical_square", cpu)
        obs = world.reset(42)
        first = (obs.color.copy(), obs.depth.copy(), world.block_poses().copy())
        oracle = Oracle(world, "rows_first", 42)
        for _ in range(3):
            obs = world.step(oracle.act(obs)).obs
        return first, world.block_poses()

    (c1, d1, p1), end1 = run()
    (c2, d2, p2), end2 = run()
    assert np.array_equal(c1, c2) and np.array_equal(d1, d2) and np.array_equal(p1, p2)
    assert np.array_equal(end1, end2)
    other = BlockWorld("vertical_square", cpu)
    other.reset(43)
    assert not np.allclose(other.block_poses(), p1)


def test_every_task_has_a_demonstrator_script():
    assert set(SCRIPTS) == set(TASKS)


@pytest.mark.slow   # ~5 s a task
@pytest.mark.parametrize("task", TASKS)
def test_oracle_solves_every_task(task, cpu):
    world = BlockWorld(task, cpu)
    wins = 0
    for seed in range(3):
        obs = world.reset(1000 + seed)
        variants = TASK_SPECS[task].variants
        oracle = Oracle(world, variants[seed % len(variants)], seed)
        res = None
        while res is None or not res.done:
            res = world.step(oracle.act(obs))
            obs = res.obs
        wins += res.success
    assert wins >= 2, f"oracle solved only {wins}/3 {task} trials"


def test_initial_states_start_clean(cpu):
    for task in ("stack", "row", "vertical_square", "unstack"):
        world = BlockWorld(task, cpu)
        obs = world.reset(7)
        assert not obs.holding and (obs.progress == 1 if task == "unstack" else obs.progress < 4)
        poses = world.block_poses()
        if task == "unstack":
            assert np.ptp(poses[:, 2]) > 0.14                 # a 4-block tower
        else:
            assert np.all(np.abs(poses[:, :2]) <= 0.224 - 0.1 + 0.03)


def test_shifted_variant_differs_from_nominal(cpu):
    nominal = BlockWorld("stack", cpu).reset(5)
    shifted_world = BlockWorld("stack", cpu, load_env("shifted"))
    shifted = shifted_world.reset(5)
    assert not np.array_equal(nominal.color, shifted.color)
    diff = np.abs(nominal.height - shifted.height)
    assert 0.0003 < np.mean(diff[nominal.height < 0.01]) < 0.01   # 2 mm depth noise, clipped at the table
    assert np.mean(shifted.height == 0.0) > 0.005                    # missing returns
    sizes = {s.size for s in shifted_world.scene.block_specs}
    assert len(sizes) > 1 and all(abs(s - 0.05) <= 0.002 for s in sizes)
    again = BlockWorld("stack", cpu, load_env("shifted")).reset(5)   # still deterministic
    assert np.array_equal(again.color, shifted.color) and np.array_equal(again.depth, shifted.depth)


@pytest.mark.parametrize("profile,grid", [
    ("grid96", {"world.heightmap_px": 96, "transporter.crop_px": 48}),
    ("grid64r16", {"world.n_rotations": 16, "transporter.n_pick_rotations": 16, "transporter.n_place_rotations": 16}),
    ("grid48", {"world.heightmap_px": 48, "transporter.crop_px": 24})])
def test_grid_profiles_are_the_cpu_profile_but_for_the_grid(profile, grid, tmp_path):
    """The grid study's profiles inherit cpu (a Hydra defaults list, read the same way by load_profile)."""
    from dataclasses import asdict

    from ssr.core.config import _group_file
    from ssr.harness.fingerprint import flatten

    got, cpu = flatten(asdict(load_profile(profile))), flatten(asdict(load_profile("cpu")))
    # and their own checkpoint folder (cpu's points at checkpoints/retrain/cpu)
    assert {k: v for k, v in got.items() if cpu[k] != v} == {"name": profile, "checkpoints": None, **grid}
    (tmp_path / "a.yaml").write_text("defaults: [b]\nname: a\n")
    (tmp_path / "b.yaml").write_text("defaults: [a]\nname: b\n")
    with pytest.raises(ValueError, match="includes itself"):
        _group_file(tmp_path / "a.yaml")
