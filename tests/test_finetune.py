"""Fine-tuned SSR (ssr_ccd_ft): labels, one learning step, the snapshot rule, leave-one-out, CLI + sweep."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO, compose, run_cli
from ssr.core.checkpoints import CheckpointError
from ssr.core.config import load_profile
from ssr.core.types import Action
from ssr.methods import build_method
from ssr.methods.spotq import finetune as ft
from ssr.methods.spotq.masks import action_mask
from ssr.methods.spotq.network import QNetwork
from ssr.methods.spotq.policy import load_spotq_file
from ssr.records.demos import Demo, DemoError, DemoStep, load_demos

PROFILE = load_profile("smoke")
PX, R = PROFILE.world.heightmap_px, PROFILE.world.n_rotations
torch.set_num_threads(1)


def frame(blocks):
    """(colour, depth) of a table with 5 x 5 px, 5 cm tall blocks centred at ``blocks`` [(row, col)]."""
    h = np.zeros((PX, PX), np.float32)
    color = np.full((PX, PX, 3), 40, np.uint8)
    for r, c in blocks:
        h[r - 2:r + 3, c - 2:c + 3] = 0.05
        color[r - 2:r + 3, c - 2:c + 3] = (200, 30, 30)
    return color, np.repeat(h[..., None], 3, axis=-1)


def hand_demo(task="row"):
    """3 grasp-place pairs of a row demo: progress after each action [1, 2, 2, 3, 3, 4]."""
    steps, blocks = [], [(8, 8), (8, 24), (24, 8), (24, 24)]
    for k, (before, after) in enumerate(zip([1, 1, 2, 2, 3, 3], [1, 2, 2, 3, 3, 4])):
        color, depth = frame(blocks)
        prim = ("grasp", "place")[k % 2]
        row, col = blocks[k // 2 + 1] if prim == "grasp" else (16, 8 + 5 * (k // 2))
        steps.append(DemoStep(color, depth, Action(prim, k % R, row, col), before, after))
    return Demo(task, 7, "hand", steps)


def test_labels_are_the_trial_reward_or_the_two_step_label():
    demo = hand_demo()
    final = frame([(16, 8), (16, 13), (16, 18), (16, 23)])
    trans = ft.demo_transitions(demo, final, "row", 0.65)
    assert [t.reward for t in trans] == [1, 2, 2, 3, 3, 4]
    # SPOT trial reward by hand: R5 = 2 x 4, R4 = 3 + .65 x 8, ... R0 = 1 + .65 x 6.819425
    expect = [5.43262625, 6.819425, 7.4145, 8.33, 8.2, 8.0]
    got = [ft.step_label(t, True, None, 0.65, 0.05, PX) for t in trans]
    assert got == pytest.approx(expect)

    # two-step: r + 0.65 x max over the next frame's mask; a huge Q outside the mask is ignored
    def q_fn(color, depth, prim):
        q = torch.zeros(R, PX, PX)
        q[2, 8, 8] = 2.0          # on a block: inside every mask
        q[1, 0, 31] = 100.0       # bare table corner: outside the grasp mask and the place mask
        return q
    assert not action_mask(trans[0].next_depth[..., 0], "place", 0.05, PX)[0, 31]
    assert ft.step_label(trans[0], False, q_fn, 0.65, 0.05, PX) == pytest.approx(1 + 0.65 * 2.0)
    assert ft.step_label(trans[3], False, q_fn, 0.65, 0.05, PX) == pytest.approx(3 + 0.65 * 2.0)
    # no final frame: the last action is terminal, its label is its reward
    last = ft.demo_transitions(demo, None, "row", 0.65)[-1]
    assert ft.step_label(last, False, q_fn, 0.65, 0.05, PX) == 4.0
    # unstack's progress rises on grasps: rewards [2, 2, 3, 3, 4, 4]
    un = hand_demo("unstack")
    for s, (b, a) in zip(un.steps, [(1, 2), (2, 2), (2, 3), (3, 3), (3, 4), (4, 4)]):
        s.progress_before, s.progress_after = b, a
    assert [t.reward for t in ft.demo_transitions(un, None, "unstack", 0.65)] == [2, 2, 3, 3, 4, 4]
    with pytest.raises(DemoError, match="grasp-place pairs"):
        ft.demo_transitions(Demo("row", 1, "x", demo.steps[:5]), None, "row", 0.65)


@pytest.mark.parametrize("train", ["all", "head"])
def test_one_step_moves_the_labelled_q_towards_its_label(train):
    torch.manual_seed(0)
    net = QNetwork.from_profile(PROFILE)
    t = ft.demo_transitions(hand_demo(), None, "row", 0.65)[2]           # pair 2's grasp, trial reward 7.4145
    y = ft.step_label(t, True, None, 0.65, 0.05, PX)
    recipe = ft.FinetuneRecipe(train=train).validate()                  # the original's SGD 1e-5, momentum 0.9
    opt = torch.optim.SGD(ft.trainable(net, train), lr=recipe.lr, momentum=recipe.momentum,
                          weight_decay=recipe.weight_decay)
    trunk = {k: v.clone() for k, v in net.state_dict().items() if "trunk" in k}

    def q_at():
        ft.set_mode(net, train)
        with torch.no_grad():
            return float(net.forward_rotation(t.color[None], t.depth[None], "grasp", [t.action.rot])[0,
                                                                                                   t.action.row,
                                                                                                   t.action.col])
    q0 = q_at()
    mask = action_mask(t.depth[..., 0], "grasp", 0.05, PX)
    loss = ft.finetune_step(net, opt, t.color, t.depth, t.action, y, mask, train, masked_zero_term=False)
    q1 = q_at()
    assert abs(y - q0) > 1 and loss == pytest.approx(abs(y - q0) - 0.5, rel=1e-5)   # Huber, beta 1
    assert abs(y - q1) < abs(y - q0) and (q1 - q0) * (y - q0) > 0
    frozen = all(torch.equal(v, net.state_dict()[k]) for k, v in trunk.items())
    assert frozen == (train == "head")


def test_snapshot_rule_keeps_the_lowest_centred_five_step_mean():
    losses = [10.0] * 75                  # snapshots after steps 25, 50, 75 (0-based 24, 49, 74)
    losses[22:27] = [1, 1, 1, 1, 1]       # window of 24: steps 22..26, mean 1
    losses[47:52] = [0, 0, 0, 0, 5]       # window of 49: mean 1, a tie: the earlier snapshot wins
    assert ft.select_snapshot(losses, 25, 5) == (24, 1.0)
    losses[72:75] = [0.5, 0.5, 0.5]       # window of 74 is cut at the end: steps 72..74, mean 0.5
    assert ft.select_snapshot(losses, 25, 5) == (74, 0.5)
    losses = [10.0] * 60
    losses[26] = 0.0                      # a low loss two steps AFTER snapshot 24 counts (centred window)
    assert ft.select_snapshot(losses, 25, 5) == (24, 8.0)
    assert ft.snapshot_steps(333, 25)[-1] == 324 and len(ft.snapshot_steps(333, 25)) == 13
    with pytest.raises(ValueError):
        ft.select_snapshot([1.0] * 24, 25, 5)


def test_kept_snapshot_is_a_copy_of_that_step_and_runs_are_deterministic():
    demos = load_demos("row", "smoke", 2)
    base = lambda: load_spotq_file(REPO / "checkpoints/smoke/spotq-unstack-s0.pt").net  # noqa: E731
    recipe = ft.FinetuneRecipe(steps=60)
    a = ft.finetune(base(), demos, [None, None], "row", "unstack", recipe, 0, "smoke")
    assert a.kept_step in (25, 50) and [s["step"] for s in a.snapshots] == [25, 50]
    assert (a.kept_step - 1, a.kept_loss) == ft.select_snapshot(a.losses, 25, 5)
    b = ft.finetune(base(), demos, [None, None], "row", "unstack", ft.FinetuneRecipe(steps=a.kept_step), 0, "smoke")
    assert b.losses == a.losses[:a.kept_step] and b.samples == a.samples[:a.kept_step]
    assert all(torch.equal(a.state_dict[k], b.final_state_dict[k]) for k in a.state_dict)
    assert any(not torch.equal(a.state_dict[k], a.final_state_dict[k]) for k in a.state_dict)
    c = ft.finetune(base(), demos, [None, None], "row", "unstack", recipe, 1, "smoke")   # another seed
    assert c.samples != a.samples


def test_the_folds_own_policy_is_never_loaded_and_no_scene_is_built(tmp_path, monkeypatch):
    import ssr.methods.spotq.policy as sp
    import ssr.world.env as env
    from ssr.finetune import FinetuneJobCfg, run_job

    loaded, real = [], sp.load_checkpoint

    def recording(path, *a, **k):
        loaded.append(Path(path).name)
        return real(path, *a, **k)
    monkeypatch.setattr(sp, "load_checkpoint", recording)
    monkeypatch.setattr(env.BlockWorld, "reset", lambda *a, **k: pytest.fail("fine-tuning built a scene"))
    metas = run_job(FinetuneJobCfg(profile=PROFILE, fold="row", steps=25, out=str(tmp_path), threads=1,
                                   progress_bar=False))
    assert loaded == ["spotq-stack-s0.pt", "spotq-unstack-s0.pt", "spotq-vertical_square-s0.pt"]
    m = metas[0]
    assert (m["task"], m["fold"], m["steps"], m["train_steps"], m["kept_step"], m["annotated_actions"]) == \
        ("stack", "row", 25, 25, 25, 12)
    assert m["base_sha256"] and len(m["demos"]) == 2 and all(len(d["sha256"]) == 64 for d in m["demos"])
    assert m["sha256"] and m["wall_time_s"] >= 0 and m["config"]["recipe"]["lr"] == 1e-5 and m["commit"]

    loaded.clear()
    policy = build_method("ssr_ccd_ft", "row", PROFILE, checkpoint_dir=tmp_path)
    assert loaded == ["spotq-stack-ft-row-s0.pt", "spotq-unstack-ft-row-s0.pt", "spotq-vertical_square-ft-row-s0.pt"]
    assert [e.name for e in policy.embedders] == ["stack-ft-row", "unstack-ft-row", "vertical_square-ft-row"]
    assert (policy.train_steps, policy.annotated_actions) == (75, 12)
    with pytest.raises(ValueError, match="leave-one-out"):
        ft.finetuned_path("row", "row", "smoke")
    with pytest.raises(CheckpointError, match="other demos"):
        ft.load_finetuned("stack", "row", "smoke", tmp_path, demo_sha256s=["0" * 64, "1" * 64])
    with pytest.raises(CheckpointError, match=r"python -m ssr\.finetune fold=row profile=smoke seed=0 train=head"):
        build_method("ssr_ccd_ft", "row", PROFILE, checkpoint_dir=tmp_path, finetune="head")


@pytest.mark.slow
def test_cli_and_smoke_sweep_of_ssr_ccd_ft(tmp_path):
    ck, runs = tmp_path / "ck", tmp_path / "runs"
    run_cli("-m", "ssr.finetune", "fold=row,unstack", "profile=smoke", "steps=25", f"out={ck}", "progress_bar=false",
            "hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={tmp_path}/h", check=True)
    assert len(list((ck / "smoke").glob("spotq-*-ft-*-s0.pt"))) == 6
    bad = run_cli("-m", "ssr.finetune", "fold=row", "train=heads", f"out={ck}", f"hydra.sweep.dir={tmp_path}/h",
                  timeout=120)
    assert bad.returncode != 0 and "expected one of [all, head]" in bad.stderr
    run_cli("-m", "ssr.sweep", "method=ssr_ccd_ft,ssr_l2cd_ft", "fold=unstack", "trials=1", "profile=smoke",
            f"out={runs}", f"++method.options.checkpoint_dir={ck}", "progress_bar=false", check=True)
    rows = [json.loads(x) for x in (runs / "index.jsonl").read_text().splitlines()]
    assert sorted((r["method"], r["fold"]) for r in rows) == [("ssr_ccd_ft", "unstack"), ("ssr_l2cd_ft", "unstack")]
    assert all(r["train_steps"] == 75 and r["annotated_actions"] == 12 for r in rows)


def test_fold_all_and_seeds_expand_to_checked_jobs_with_the_same_paths(capsys):
    """The sweeper's job list for fold=all seed=0,1,2, each job composed and checked as before launch."""
    from ssr.core.config import TASKS
    from ssr.finetune import APP, _out_dir, resolve
    from ssr.harness.sweeper import BadInput, check_command_line, job_list

    jobs = [j for batch in job_list(["fold=all", "seed=0,1,2", "profile=smoke"], APP) for j in batch]
    checked = [resolve(compose("finetune", *j)) for j in jobs]
    assert compose("finetune", "fold=all").fold == "all"      # --cfg job shows it unexpanded
    with pytest.raises(BadInput, match="steps=10 must be >= snapshot_every=25"):
        resolve(compose("finetune", "fold=row", "steps=10"))
    with pytest.raises(BadInput, match="fold=all reached a job"):
        resolve(compose("finetune", "fold=all"))
    assert _out_dir(resolve(compose("finetune", "out=elsewhere"))) == REPO / "elsewhere"
    assert [(j.fold, j.seed) for j in checked] == [(f, s) for f in TASKS for s in (0, 1, 2)]
    assert {_out_dir(j) for j in checked} == {REPO / "checkpoints"}
    assert ft.finetuned_path("stack", "row", "smoke", _out_dir(checked[5]), checked[5].seed) == \
        REPO / "checkpoints" / "smoke" / "spotq-stack-ft-row-s2.pt"
    for argv, want in ((["fold=stak"], "error: unknown fold 'stak'; valid: stack, row, unstack, vertical_square, all"),
                       (["train=heads"], "Invalid value 'heads', expected one of [all, head]"),
                       (["sed=1"], "Key 'sed' not in 'FinetuneJobCfg'")):
        with pytest.raises(SystemExit) as e:
            check_command_line(argv, APP)
        err = capsys.readouterr().err
        assert e.value.code == 2 and want in err and len(err.splitlines()) == 1, err
