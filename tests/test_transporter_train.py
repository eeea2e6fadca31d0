"""TransporterNet training, resume, checkpoint and policy, on synthetic demos (stand-ins for ssr.records.demos)."""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import types
from types import SimpleNamespace as NS

import numpy as np
import pytest
import torch

from conftest import compose, one_line_usage_error, run_cli  # tests/ is on sys.path (rootdir import mode)
from ssr.core.checkpoints import CheckpointError, load_checkpoint
from ssr.core.config import load_profile
from ssr.core.geometry import pixel_to_world, resolution
from ssr.core.types import Action, Observation
from ssr.methods.transporter.agent import TransporterPolicy, build_transporter
from ssr.methods.transporter.network import TransporterModel, preprocess
from ssr.methods.transporter.train import TransporterTrainError, samples_from_demos, train, train_fold

torch.set_num_threads(1)
PX = 32
RED, YELLOW, BLUE, GREEN, GRAY = (220, 30, 30), (230, 210, 40), (40, 60, 220), (40, 180, 60), (128, 128, 128)
SQUARE = [(u, v) for u in (-1, 0, 1) for v in (-1, 0, 1)]  # a 3 x 3 px block (4.2 cm at px=32)


def profile(**transporter):
    """The smoke world (px 32, 4 rotations) with crop 16: an 8 px crop leaves the 1/8 bottleneck 1x1."""
    return load_profile("smoke", {"transporter": {"crop_px": 16, **transporter}})


def draw(objects, px=PX):
    """objects: [(cells [((u, v), rgb)], (row, col), yaw_deg, height_m)] drawn in world coordinates."""
    rows, cols = np.meshgrid(np.arange(px), np.arange(px), indexing="ij")
    x, y = pixel_to_world(rows, cols, px)
    color, height = np.zeros((px, px, 3), np.uint8), np.zeros((px, px), np.float32)
    for cells, (r0, c0), yaw, h in objects:
        cx, cy = pixel_to_world(r0, c0, px)
        a = math.radians(yaw)
        u = np.round((math.cos(a) * (x - cx) + math.sin(a) * (y - cy)) / resolution(px)).astype(int)
        v = np.round((-math.sin(a) * (x - cx) + math.cos(a) * (y - cy)) / resolution(px)).astype(int)
        for (cu, cv), rgb in cells:
            m = (u == cu) & (v == cv)
            color[m], height[m] = rgb, h
    return color, height


def pair_of_blocks(c1, c2):
    """Two blocks side by side (c1 at the anchor, c2 one block along +x): turning it is visible."""
    return [((u, v), c1) for u, v in SQUARE] + [((u + 3, v), c2) for u, v in SQUARE]


# (pick pixel, pair yaw, place pixel, base yaw, distractor block pixels)
SCENES = [((8, 8), 0, (22, 20), 90, [(5, 24)]),
          ((24, 6), 90, (10, 18), 180, [(26, 26)]),
          ((20, 24), 270, (8, 10), 0, [(16, 4)])]


def synthetic_demo(seed=5, task="stack"):
    """3 grasp/place pairs: grasp the red block of a red-yellow pair, put it on the blue block of a
    blue-green pair, turned to the base's yaw. Grasp rot = pair yaw mod 180 deg (parallel jaw);
    place rot = grasp rot + (base yaw - pair yaw)."""
    steps = []
    for k, (p, a, q, b, others) in enumerate(SCENES):
        objs = [(pair_of_blocks(RED, YELLOW), p, a, 0.05), (pair_of_blocks(BLUE, GREEN), q, b, 0.05)]
        objs += [([(c, GRAY) for c in SQUARE], d, 0, 0.05) for d in others]
        color, h = draw(objs)
        depth = np.repeat(h[..., None], 3, -1)
        g = (a // 90) % 2
        steps.append(NS(color=color, depth=depth, action=Action("grasp", g, *p),
                        progress_before=k + 1, progress_after=k + 1))
        steps.append(NS(color=color, depth=depth, action=Action("place", (g + (b - a) // 90) % 4, *q),
                        progress_before=k + 1, progress_after=k + 2))
    return NS(task=task, seed=seed, steps=steps)


def small_profile(every_s=1e9):
    return profile(width_mult=0.125, checkpoint_every_s=every_s)


def test_resume_carries_the_step_count_and_matches_an_uninterrupted_run(tmp_path):
    demo, prof = synthetic_demo(), small_profile()
    full = train([demo], prof, steps=6, run_dir=tmp_path / "a", checkpoint_path=tmp_path / "a.pt", progress=False)
    calls = {"n": 0}

    def stop_after_3():
        calls["n"] += 1
        return calls["n"] > 3

    part = train([demo], prof, steps=6, run_dir=tmp_path / "b", checkpoint_path=tmp_path / "b.pt", progress=False,
                 stop=stop_after_3)
    assert (part.completed, part.steps, part.checkpoint_path) == (False, 3, None)
    assert not (tmp_path / "b.pt").exists()
    rest = train([demo], prof, steps=6, run_dir=tmp_path / "b", checkpoint_path=tmp_path / "b.pt", progress=False)
    assert rest.completed and rest.steps == 6 and len(rest.losses) == 6
    assert rest.losses == full.losses
    for k, v in full.model.state_dict().items():
        assert torch.equal(v, rest.model.state_dict()[k]), k
    assert rest.sidecar["train_steps"] == 6
    # extending a finished run continues from its count
    more = train([demo], prof, steps=8, run_dir=tmp_path / "b", checkpoint_path=tmp_path / "b.pt", progress=False)
    assert more.steps == 8 and len(more.losses) == 8 and more.losses[:6] == full.losses


def test_resume_refuses_a_different_setup(tmp_path):
    demo, prof = synthetic_demo(), small_profile()
    train([demo], prof, steps=2, run_dir=tmp_path, checkpoint_path=None, progress=False)
    with pytest.raises(TransporterTrainError, match="seed"):
        train([demo], prof, steps=3, run_dir=tmp_path, checkpoint_path=None, progress=False, seed=1)
    with pytest.raises(TransporterTrainError, match="already has 2 steps"):
        train([demo], prof, steps=1, run_dir=tmp_path, checkpoint_path=None, progress=False)
    res = train([demo], prof, steps=1, run_dir=tmp_path, checkpoint_path=None, progress=False, fresh=True)
    assert res.steps == 1


def test_resume_refuses_other_demos_at_the_same_seeds(tmp_path):
    """Another demo_dir= holds other demos at the same seeds: its sha256s tell them apart."""
    from ssr.methods.transporter.train import signature_diff

    demo, prof = synthetic_demo(), small_profile()
    demo.sha256 = "a" * 64
    train([demo], prof, steps=2, run_dir=tmp_path, checkpoint_path=None, progress=False)
    other = synthetic_demo()
    other.sha256 = "b" * 64
    with pytest.raises(TransporterTrainError, match="made with different demo_sha256; pass fresh=true"):
        train([other], prof, steps=3, run_dir=tmp_path, checkpoint_path=None, progress=False)
    assert train([demo], prof, steps=3, run_dir=tmp_path, checkpoint_path=None, progress=False).steps == 3
    # a state saved before the default demos' sha256s were in the signature: compared on the rest
    ours = {"seed": 0, "demo_seeds": [5], "demo_sha256": ["a" * 64]}
    assert signature_diff(ours, {"seed": 0, "demo_seeds": [5]}) == []
    assert signature_diff(ours, {"seed": 1, "demo_seeds": [5]}) == ["seed"]
    assert signature_diff(ours, {"seed": 0, "demo_seeds": [5], "demo_sha256": ["b" * 64]}) == ["demo_sha256"]
    assert signature_diff({**ours, "demo_set": "x"}, {"seed": 0, "demo_seeds": [5], "demo_set": "x"}) == \
        ["demo_sha256"]   # a set's state always carried its sha256s


def test_periodic_resume_state_is_written(tmp_path):
    train([synthetic_demo()], small_profile(every_s=0.0), steps=2, run_dir=tmp_path, checkpoint_path=None,
          progress=False)
    st = torch.load(tmp_path / "resume.pt", weights_only=True)
    assert st["step"] == 2 and len(st["losses"]) == 2


def test_checkpoint_sidecar_and_policy_round_trip(tmp_path):
    demos, prof = [synthetic_demo(seed=5), synthetic_demo(seed=7)], small_profile()
    demos[0].sha256, demos[1].sha256 = "a" * 64, "b" * 64   # as ssr.records.demos.load_demos sets it
    res = train(demos, prof, steps=3, run_dir=tmp_path / "run", checkpoint_path=tmp_path / "transporter-stack.pt",
                progress=False)
    payload, side = load_checkpoint(tmp_path / "transporter-stack.pt")
    assert side["train_steps"] == 3 and side["actions"] == 0 and side["annotated_actions"] == 12
    assert side["demo_sha256"] == ["a" * 64, "b" * 64] and "demo_set" not in side  # default demos named too
    assert side["n_demos"] == 2 and side["demo_seeds"] == [5, 7] and len(side["loss_tail"]) == 3
    assert side["config"]["model"] == res.model.config and side["wall_time_s"] > 0
    pol = build_transporter("stack", prof, checkpoint=tmp_path / "transporter-stack.pt")
    assert pol.train_steps == 3 and pol.annotated_actions == 12
    s = samples_from_demos(demos, PX, 4)[0]
    obs = Observation(s.color, np.repeat(s.height[..., None], 3, -1), 1, False)
    want = res.model.eval().predict(preprocess(s.color, s.height))
    action, decision = pol.act(obs)
    assert (action.primitive, action.rot, action.row, action.col) == (
        "grasp", *(want["pick"][k] for k in ("rot", "row", "col")))
    assert decision["place"] == {k: want["place"][k] for k in ("rot", "row", "col", "score")}


def test_builder_errors(tmp_path):
    prof = small_profile()
    with pytest.raises(CheckpointError, match="python -m baselines.transporter.train fold=row profile=smoke"):
        build_transporter("row", prof, checkpoint=tmp_path / "missing.pt")
    with pytest.raises(ValueError, match="valid: stack, row, unstack, vertical_square"):
        build_transporter("pyramid", prof)
    with pytest.raises(CheckpointError, match="heightmap_px=32"):
        TransporterPolicy(TransporterModel.from_profile(prof), load_profile("cpu"))


def test_policy_grasp_then_remembered_place(tmp_path):
    prof = small_profile()
    torch.manual_seed(0)
    pol = TransporterPolicy(TransporterModel.from_profile(prof), prof)
    s = samples_from_demos([synthetic_demo()], PX, 4)[0]
    depth = np.repeat(s.height[..., None], 3, -1)
    pol.reset({"trial": 0})
    a1, d1 = pol.act(Observation(s.color, depth, 1, holding=False))
    assert a1.primitive == "grasp" and d1["place_source"] == "planned" and d1["method"] == "transporter"
    assert [p["label"] for p in d1["points"]] == ["pick", "place"]
    assert d1["points"][0]["px"] == [a1.row, a1.col] and d1["pick"]["rot"] == a1.rot
    blank = Observation(np.zeros_like(s.color), np.zeros_like(depth), 1, holding=True)  # the scene changed
    a2, d2 = pol.act(blank)
    assert d2["place_source"] == "remembered" and d2["place"] == d1["place"]
    assert (a2.primitive, a2.rot, a2.row, a2.col) == ("place", *(d1["place"][k] for k in ("rot", "row", "col")))
    a3, d3 = pol.act(blank)  # nothing remembered any more: recomputed from the current observation
    assert a3.primitive == "place" and d3["place_source"] == "recomputed"
    pol.act(Observation(s.color, depth, 1, holding=False))
    pol.reset({"trial": 1})
    assert pol.act(blank)[1]["place_source"] == "recomputed"


def test_bad_demos_are_refused():
    demo = synthetic_demo()
    demo.steps = demo.steps[1:] + demo.steps[:1]
    with pytest.raises(TransporterTrainError, match="expected grasp,place"):
        samples_from_demos([demo], PX, 4)
    with pytest.raises(TransporterTrainError, match=r"needs \(64, 64, 3\)"):
        samples_from_demos([synthetic_demo()], 64, 4)


@pytest.mark.parametrize("argv,want", [
    (["fold=pyramid"], "error: unknown fold 'pyramid'; valid: stack, row, unstack, vertical_square, all"),
    (["profile=laptop"], "error: unknown profile 'laptop'; valid: cpu, grid48, grid64r16, grid96, paper, smoke"),
    (["stepz=3"], "Key 'stepz' not in 'TransporterTrainCfg'"),
])
def test_cli_errors_are_one_line_naming_the_valid_choices(argv, want, capsys):
    from ssr.train_transporter import APP

    assert want in one_line_usage_error(APP, argv, capsys)


@pytest.mark.slow
def test_cli_errors_from_the_command_line():
    proc = run_cli("-m", "baselines.transporter.train", "fold=pyramid", timeout=300)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines()[-1] == \
        "error: unknown fold 'pyramid'; valid: stack, row, unstack, vertical_square, all", proc.stderr
    proc = run_cli("-m", "baselines.transporter.train", "fold=row", "steps=-2", timeout=300)
    assert proc.returncode == 2 and "steps=-2: must be >= 0" in proc.stderr, proc.stderr


def test_job_checks(tmp_path):
    from ssr.harness.sweeper import BadInput
    from ssr.train_transporter import resolve

    dirs = [f"run_dir={tmp_path}/r", f"checkpoint_dir={tmp_path}/c"]
    assert resolve(compose("train_transporter", "fold=row", "profile=smoke", *dirs)).fold == "row"
    for bad, want in (("fold=all", "fold=all reached a job"), ("seed=-1", "seed=-1: training seeds are >= 0"),
                      ("n_demos=0", "n_demos=0: need at least 1")):
        with pytest.raises(BadInput, match=want):
            resolve(compose("train_transporter", "fold=row", "profile=smoke", *dirs, bad) if bad != "fold=all" else
                    compose("train_transporter", bad, "profile=smoke", *dirs))


@pytest.fixture
def fake_demo_module(monkeypatch):
    """ssr.records.demos stand-in: load_demos(task, profile_name, n) -> n synthetic demos of that task."""
    calls = []

    def load_demos(task, profile_name, n, root=None):
        calls.append((task, profile_name, n))
        return [synthetic_demo(seed=900 + i, task=task) for i in range(n)]

    monkeypatch.setitem(sys.modules, "ssr.records.demos", types.ModuleType("ssr.records.demos"))
    sys.modules["ssr.records.demos"].load_demos = load_demos
    return calls


def test_cli_trains_resumes_and_writes_the_checkpoint(tmp_path, fake_demo_module):
    dirs = dict(run_root=tmp_path / "runs" / "transporter", checkpoint_root=tmp_path / "checkpoints")
    res = train_fold("row", load_profile("smoke"), steps=2, **dirs)
    assert fake_demo_module == [("row", "smoke", 2)]
    ckpt = tmp_path / "checkpoints" / "smoke" / "transporter-row-s0.pt"
    _, side = load_checkpoint(ckpt)
    assert res.steps == 2 and side["train_steps"] == 2 and side["annotated_actions"] == 12 and side["tasks"] == ["row"]
    assert (tmp_path / "runs" / "transporter" / "smoke" / "row" / "s0" / "resume.pt").exists()
    assert train_fold("row", load_profile("smoke"), steps=3, **dirs).steps == 3
    assert load_checkpoint(ckpt)[1]["train_steps"] == 3


def test_cli_sigterm_saves_the_resume_state(tmp_path, fake_demo_module):
    # after the model is built, even on a loaded machine
    timer = threading.Timer(2.5, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    try:
        res = train_fold("stack", load_profile("smoke"), steps=100000, run_root=tmp_path / "runs" / "transporter",
                         checkpoint_root=tmp_path / "checkpoints")
    finally:
        timer.cancel()
    assert not res.completed and 0 < res.steps < 100000
    st = torch.load(tmp_path / "runs" / "transporter" / "smoke" / "stack" / "s0" / "resume.pt", weights_only=True)
    assert st["step"] == res.steps
    assert not (tmp_path / "checkpoints" / "smoke" / "transporter-stack-s0.pt").exists()
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
