"""Human-like demo sets (``python -m ssr.demos ... demo_noise_mm= demo_noise_deg= set=``), on smoke.

One module fixture makes four sets of the row task: a noisy one twice, the default demos and a
sigma-0 set; the tests read them."""
from __future__ import annotations

import json
import shutil
from pathlib import Path
from types import SimpleNamespace as NS

import numpy as np
import pytest

from ssr.core.config import load_profile
from ssr.core.geometry import resolution
from ssr.core.types import Action
from ssr.demos import main, scripted_set
from ssr.records.demos import DemoError, demo_path, demo_set_root, load_demo, load_demos
from ssr.world.demonstrator import NOISE_STREAM, ClickNoise

TASK, SET = "row", "noise-5mm"
NOISY = [f"task={TASK}", "n=2", "profile=smoke", "demo_noise_mm=5", "demo_noise_deg=5", f"set={SET}"]


def files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def sidecars(root: Path, task: str = TASK) -> list[dict]:
    return [json.loads(demo_path(task, "smoke", i, root).with_suffix(".json").read_text()) for i in range(2)]


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("demo-sets")
    for out in ("a", "b"):
        assert main([*NOISY, f"out={tmp / out}"]) == 0
    assert main([f"task={TASK}", "n=2", "profile=smoke", f"out={tmp / 'default'}"]) == 0
    assert main([f"task={TASK}", "n=2", "profile=smoke", "set=zero", f"out={tmp / 'default'}"]) == 0
    return NS(a=tmp / "a", b=tmp / "b", noisy=demo_set_root(SET, tmp / "a"), default=tmp / "default",
              zero=demo_set_root("zero", tmp / "default"))


def test_same_command_gives_identical_files(sets):
    a, b = files(sets.a), files(sets.b)
    assert a == b and len(a) == 4


def test_sidecar_records_the_seeded_noise_and_the_redos(sets):
    prof = load_profile("smoke")
    demos = load_demos(TASK, "smoke", 2, sets.noisy, px=prof.world.heightmap_px)
    for side, demo in zip(sidecars(sets.noisy), demos):
        assert (side["set"], side["sigma_mm"], side["sigma_deg"]) == (SET, 5.0, 5.0)
        assert side["sha256"] == demo.sha256
        assert side["redos"] == len(side["failed_seeds"]) and demo.seed not in side["failed_seeds"]
        assert side["redo"] == "scene" and side["noise_seed"][:2] == [demo.seed, NOISE_STREAM]
        assert side["noise_seed"][2:] == ([side["failed_clicks"]] if side["failed_clicks"] else [])
        assert demo.noise == {k: side[k] for k in ("sigma_mm", "sigma_deg", "noise_seed", "offsets", "redo",
                                                   "failed_clicks")}
        assert len(side["offsets"]) == 6
    # the noise moved a kept click, or broke a clicking that was then redone (on smoke's 14 mm pixels
    # row's kept 5 mm demos can be all-zero offsets: the kept demos are the lucky draws)
    assert any(any(o) for side in sidecars(sets.noisy) for o in side["offsets"]) \
        or any(side["failed_clicks"] for side in sidecars(sets.noisy))


def test_the_noisy_action_is_the_one_executed_and_recorded(sets):
    from ssr.world.demonstrator import Oracle
    from ssr.world.env import BlockWorld

    prof, noise = load_profile("smoke"), ClickNoise(5, 5)
    demo = load_demo(demo_path(TASK, "smoke", 0, sets.noisy))
    with BlockWorld(TASK, prof) as world:
        clean = Oracle(world, demo.variant, demo.seed).act(world.reset(demo.seed, clean=True))
    first = demo.steps[0].action
    rng = noise.rng(demo.seed, demo.noise["failed_clicks"])
    assert first == noise.perturb(clean, rng, prof.world.heightmap_px, prof.world.n_rotations)
    assert demo.noise["offsets"][0][:2] == [first.row - clean.row, first.col - clean.col]
    assert [s.progress_after for s in demo.steps] == [1, 2, 2, 3, 3, 4]   # the task check held on the noisy run


def test_sigma_zero_gives_the_default_demos(sets):
    from ssr.records import read_trial

    for i in range(2):   # the same record but for its log times (a set's are the steps)
        plain, zero = (read_trial(demo_path(TASK, "smoke", i, root)) for root in (sets.default, sets.zero))
        assert (plain.metadata, plain.steps, plain.summary, plain.n_messages) == \
            (zero.metadata, zero.steps, zero.summary, zero.n_messages)
        assert all(np.array_equal(plain.images[t][k], zero.images[t][k]) for t in plain.images for k in plain.images[t])
    for plain, side in zip(sidecars(sets.default), sidecars(sets.zero)):
        assert {k: v for k, v in side.items() if k in plain} == {**plain, "sha256": side["sha256"],
                                                                 "size_bytes": side["size_bytes"]}
        assert (side["set"], side["sigma_mm"], side["sigma_deg"]) == ("zero", 0.0, 0.0) and "offsets" not in side
    noisy = {s["sha256"] for s in sidecars(sets.noisy)}
    assert not noisy & {s["sha256"] for s in sidecars(sets.default) + sidecars(sets.zero)}


def test_points_round_to_pixels_and_angles_snap_to_the_grid():
    px, R, sigma_mm, sigma_deg = 32, 4, 20.0, 60.0
    noise, action = ClickNoise(sigma_mm, sigma_deg), Action("place", 1, 0, 30)
    rng, ref = noise.rng(5), np.random.default_rng([5, NOISE_STREAM])
    got = [noise.perturb(action, rng, px, R) for _ in range(300)]
    for a in got:
        z = ref.standard_normal(3)
        sigma_px = sigma_mm / 1000 / resolution(px)
        assert a.row == min(max(round(0 + z[0] * sigma_px), 0), px - 1)
        assert a.col == min(max(round(30 + z[1] * sigma_px), 0), px - 1)
        assert a.rot == (1 + round(z[2] * sigma_deg / (360 / R))) % R   # the nearest of the R yaws
        a.validate(R, px)
    assert {a.rot for a in got} == set(range(R)) and {a.row for a in got} >= {0, 1}
    assert ClickNoise(0, 0).perturb(action, rng, px, R) == action and not ClickNoise().active
    with pytest.raises(ValueError, match="demo_noise_deg=-1: a noise sigma is a finite number >= 0"):
        ClickNoise(1, -1)


def _drop_a_place(clean_seed: int):
    """No noise, but the first clicking of ``clean_seed`` drops its first place in a corner."""
    class DropAPlace(ClickNoise):
        seeds: list = []

        def rng(self, scene_seed, click=0):
            self.seeds.append((scene_seed, click))
            return super().rng(scene_seed, click)

        def perturb(self, action, rng, px, n_rotations):
            if action.primitive == "place" and self.seeds.count((clean_seed, 0)) == 1:
                self.seeds.append((clean_seed, 0))   # once
                return Action("place", action.rot, 0, 0)
            return action
    return DropAPlace(1.0)


def test_a_demo_the_noise_breaks_is_clicked_again_on_its_own_scene(sets):
    """redo=scene (the default): the noiseless set's scenes and variants are kept; only the clicks differ."""
    zero = sidecars(sets.zero)
    noise = _drop_a_place(zero[0]["seed"])
    demos, failed = scripted_set(TASK, load_profile("smoke"), 2, noise)
    assert [(d.seed, d.variant) for d in demos] == [(s["seed"], s["variant"]) for s in zero]
    assert failed == zero[0]["failed_seeds"]   # only the seeds the noiseless demonstrator fails on
    assert [d.noise["failed_clicks"] for d in demos] == [1, 0]
    assert demos[0].noise["noise_seed"] == [zero[0]["seed"], NOISE_STREAM, 1] and demos[0].noise["redo"] == "scene"
    assert (zero[0]["seed"], 1) in noise.seeds
    assert all([s.progress_after for s in d.steps] == [1, 2, 2, 3, 3, 4] for d in demos)


def test_redo_seed_redoes_a_broken_demo_from_the_next_seed(sets):
    """The first rule (the committed demos/sets/noise-* were made with it): a redo moves the scene."""
    zero = sidecars(sets.zero)
    clean_seeds, clean_failed = [s["seed"] for s in zero], zero[0]["failed_seeds"]
    demos, failed = scripted_set(TASK, load_profile("smoke"), 2, _drop_a_place(clean_seeds[0]), redo="seed")
    assert [s for s in failed if s < clean_seeds[1]] == sorted(clean_failed + [clean_seeds[0]])   # one redo more
    assert demos[0].seed == clean_seeds[1] and demos[1].seed > clean_seeds[1]
    assert all("failed_clicks" not in d.noise for d in demos)
    assert all([s.progress_after for s in d.steps] == [1, 2, 2, 3, 3, 4] for d in demos)


@pytest.mark.parametrize("redo, want", [
    ("seed", "produced only 0 clean demos of row in 1 seeds; lower demo_noise_mm"),
    ("scene", r"noisy clicks failed row's scene \d+ 1 times; lower demo_noise_mm / demo_noise_deg, or use redo=seed")])
def test_too_much_noise_is_one_line(monkeypatch, tmp_path, redo, want):
    import ssr.demos

    monkeypatch.setattr(ssr.demos, "MAX_SEED_TRIES" if redo == "seed" else "MAX_CLICK_TRIES", 1)
    with pytest.raises(SystemExit, match=want) as e:
        main(["task=row", "n=1", "profile=smoke", "demo_noise_mm=500", "set=wild", f"redo={redo}", f"out={tmp_path}"])
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("argv, want", [
    (["task=all", "demo_noise_mm=5", "demo_noise_deg=5"],
     "error: noisy demos go to a named set, never over the default demos; add set=NAME, e.g.: "
     "python -m ssr.demos task=all profile=cpu demo_noise_mm=5 demo_noise_deg=5 set=noise-5mm"),
    (["record", "task=row", "demo_noise_mm=5", "set=x"], "error: demo_noise_mm= and demo_noise_deg= noise the"),
    (["demo_noise_mm=-2", "set=x"], "error: demo_noise_mm=-2.0: a noise sigma is a finite number >= 0"),
    (["demo_noise_mm=nan", "set=x"], "error: demo_noise_mm=nan: a noise sigma is a finite number >= 0"),
    (["set=../up"], "error: set='../up': a set name is one plain folder name"),
    (["demo_noise_mm=5", "set=x", "redo=retry"], "error: redo='retry': valid: scene, seed"),
    (["task=all", "demo_noise_mm=5", "demo_noise_deg=5", "redo=seed"],
     "error: noisy demos go to a named set, never over the default demos; add set=NAME, e.g.: "
     "python -m ssr.demos task=all profile=cpu demo_noise_mm=5 demo_noise_deg=5 set=noise-5mm redo=seed"),
])
def test_bad_noise_requests_are_refused(argv, want, tmp_path):
    with pytest.raises(SystemExit) as e:
        main([*argv, f"out={tmp_path}"])
    assert str(e.value).startswith(want) and "\n" not in str(e.value)
    assert not any(tmp_path.iterdir())


def test_a_missing_set_demo_names_the_command_that_makes_that_set(sets, tmp_path):
    root = tmp_path / "sets" / SET
    shutil.copytree(sets.noisy, root)
    demo_path(TASK, "smoke", 1, root).unlink()
    with pytest.raises(DemoError, match="create it with: python -m ssr.demos task=row n=2 profile=smoke "
                                        f"demo_noise_mm=5 demo_noise_deg=5 set={SET}$"):
        load_demos(TASK, "smoke", 2, root)
    with pytest.raises(DemoError, match=r"set=ghost \(add the demo_noise_mm= and demo_noise_deg= it was made with\)"):
        load_demos(TASK, "smoke", 2, demo_set_root("ghost", tmp_path))
    for side in root.rglob("demo_*.json"):   # a set made before redo= existed: the first rule, redo=seed
        meta = json.loads(side.read_text())
        side.write_text(json.dumps({k: v for k, v in meta.items() if k not in ("redo", "failed_clicks")}))
    with pytest.raises(DemoError, match=f"demo_noise_mm=5 demo_noise_deg=5 set={SET} redo=seed$"):
        load_demos(TASK, "smoke", 2, root)


def test_transporter_trains_on_a_set_beside_the_shipped_checkpoint(sets, tmp_path):
    from conftest import compose  # tests/ is on sys.path (rootdir import mode)
    from ssr.core.checkpoints import CheckpointError
    from ssr.harness.sweeper import BadInput
    from ssr.methods.transporter.agent import build_transporter
    from ssr.methods.transporter.layout import fold_paths
    from ssr.methods.transporter.train import train_fold
    from ssr.train_transporter import _finished, _paths, resolve

    prof = load_profile("smoke")
    res = train_fold(TASK, prof, steps=2, run_root=tmp_path / "r", checkpoint_root=tmp_path / "c",
                     demo_root=sets.a, progress=False, demo_set=SET)
    ckpt = tmp_path / "c" / "sets" / SET / "smoke" / f"transporter-{TASK}-s0.pt"
    assert res.checkpoint_path == ckpt and not (tmp_path / "c" / "smoke").exists()
    assert (res.sidecar["demo_set"], res.sidecar["demo_sha256"]) == (SET, [s["sha256"] for s in sidecars(sets.noisy)])
    assert res.sidecar["make_cmd"] == f"python -m baselines.transporter.train fold={TASK} profile=smoke seed=0 " \
                                      f"demo_set={SET}"
    policy = build_transporter(TASK, prof, checkpoint=ckpt)   # the sweep's method.options.checkpoint=
    assert policy.checkpoint_hashes == {"transporter": res.sidecar["sha256"]}
    with pytest.raises(CheckpointError, match="fold=row by its sidecar, but fold=stack"):
        build_transporter("stack", prof, checkpoint=ckpt)

    dirs = [f"run_dir={tmp_path / 'r'}", f"checkpoint_dir={tmp_path / 'c'}", f"demo_dir={sets.a}"]
    c = resolve(compose("train_transporter", f"fold={TASK}", "profile=smoke", f"demo_set={SET}", *dirs))
    run, path = _paths(c)
    assert (run.parent, path) == fold_paths(TASK, "smoke", 0, tmp_path / "r", tmp_path / "c", SET) and path == ckpt
    assert _finished(ckpt, c, 2)["sha256"] == res.sidecar["sha256"]
    remade = tmp_path / "remade"   # the set remade under its name, with other demos: trained again
    shutil.copytree(sets.a, remade)
    root = demo_set_root(SET, remade)
    shutil.copy(demo_path(TASK, "smoke", 0, root), demo_path(TASK, "smoke", 1, root))
    c.demo_dir = str(remade)
    assert _finished(ckpt, c, 2) is None
    # the default demos, trained from one demo_dir=: finished there, trained again from another
    res = train_fold(TASK, prof, steps=2, run_root=tmp_path / "r", checkpoint_root=tmp_path / "c",
                     demo_root=sets.default, progress=False)
    plain = [f"run_dir={tmp_path / 'r'}", f"checkpoint_dir={tmp_path / 'c'}"]
    c = resolve(compose("train_transporter", f"fold={TASK}", "profile=smoke", *plain, f"demo_dir={sets.default}"))
    assert _finished(res.checkpoint_path, c, 2)["sha256"] == res.sidecar["sha256"]
    c = resolve(compose("train_transporter", f"fold={TASK}", "profile=smoke", *plain, f"demo_dir={sets.noisy}"))
    assert _finished(res.checkpoint_path, c, 2) is None   # the noisy set's files, at the default layout
    c.demo_dir = str(tmp_path / "nowhere")   # demos not here: the sidecar cannot be checked, so it is trusted
    assert _finished(res.checkpoint_path, c, 2)["sha256"] == res.sidecar["sha256"]
    with pytest.raises(BadInput, match="a set name is one plain folder name"):
        resolve(compose("train_transporter", f"fold={TASK}", "profile=smoke", "demo_set=.hidden", *dirs))


@pytest.mark.slow
def test_transporter_layout_loads_without_torch():
    """The training CLI names its paths (its checks, the Ctrl-C summary) without loading torch."""
    import subprocess
    import sys
    code = ("import sys, ssr.train_transporter, ssr.methods.transporter.layout; "
            "print(sorted(m for m in ('torch', 'ssr.methods.transporter.train') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
