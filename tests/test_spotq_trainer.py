"""SPOT-Q training on the real world (smoke profile): shipping, kill-and-resume, CLI."""
import csv
import json

import pytest
import torch

pytest.importorskip("pybullet")
env = pytest.importorskip("ssr.world.env")

from ssr.config import load_profile  # noqa: E402
from ssr.pretrain import main as pretrain_main  # noqa: E402
from ssr.pretrain import parse_args  # noqa: E402
from ssr.spotq.policy import load_spotq  # noqa: E402
from ssr.spotq.trainer import SpotQTrainer, epsilon, train_seed, val_seeds  # noqa: E402

torch.set_num_threads(1)


class Killed(Exception):
    pass


def killing_factory(after_steps):
    """A real BlockWorld whose step() raises after ``after_steps`` steps (a simulated kill)."""
    def make(task, profile):
        world = env.BlockWorld(task, profile)
        real_step, calls = world.step, [0]

        def step(action):
            calls[0] += 1
            if calls[0] > after_steps:
                raise Killed()
            return real_step(action)
        world.step = step
        return world
    return make


def smoke(**spotq):
    return load_profile("smoke", {"spotq": {"checkpoint_every_s": 0.0, **spotq}})


def test_short_run_ships_checkpoint_and_sidecar(tmp_path):
    prof = smoke(train_actions=7)
    meta = SpotQTrainer("stack", prof, run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck",
                        progress_bar=False).run()
    assert (tmp_path / "ck" / "smoke" / "spotq-stack-s0.pt").exists()
    side = json.loads((tmp_path / "ck" / "smoke" / "spotq-stack-s0.json").read_text())
    assert side["sha256"] == meta["sha256"] and len(side["sha256"]) == 64
    assert side["actions"] == side["annotated_actions"] == 7
    assert side["train_steps"] >= 7  # one two-step backprop per action, plus replays
    assert side["success_rate_n"] == prof.spotq.eval_trials and 0.0 <= side["success_rate"] <= 1.0
    assert side["success_rate_split"] == "validation"
    assert side["config"]["world"]["heightmap_px"] == 32 and side["commit"] and side["wall_time_s"] > 0
    emb = load_spotq("stack", "smoke", checkpoint_dir=tmp_path / "ck")
    assert emb.train_steps == side["train_steps"] and emb.annotated_actions == 7
    rows = list(csv.DictReader(open(tmp_path / "run" / "learning_curve.csv")))
    assert len(rows) >= 1 and int(rows[0]["trial_actions"]) == prof.spotq.trial_actions  # 6-action budget
    assert (tmp_path / "run" / "learning_curve.png").stat().st_size > 1000
    # re-running the finished command does not retrain
    again = SpotQTrainer("stack", prof, run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck",
                         progress_bar=False).run()
    assert again["sha256"] == meta["sha256"] and again["train_steps"] == meta["train_steps"]


def test_kill_and_resume_continues_counts(tmp_path):
    prof = smoke(train_actions=10, replay_per_action=1)
    kw = dict(run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck", progress_bar=False)
    with pytest.raises(Killed):
        SpotQTrainer("row", prof, world_factory=killing_factory(8), **kw).run()
    saved = torch.load(tmp_path / "run" / "resume.pt", weights_only=True)
    assert saved["counters"]["actions"] == 8 and not saved["finished"]
    steps_at_kill = saved["counters"]["train_steps"]
    assert steps_at_kill >= 8
    trials_at_kill = saved["counters"]["trials"]

    resumed = SpotQTrainer("row", prof, **kw)
    assert resumed.load_resume()
    assert resumed.c.actions == 8 and resumed.c.train_steps == steps_at_kill
    assert resumed.c.partial_trials == 1  # the trial in flight at the kill, closed
    meta = SpotQTrainer("row", prof, **kw).run()
    assert meta["actions"] == 10 and meta["annotated_actions"] == 10
    assert meta["train_steps"] >= steps_at_kill + 2
    rows = list(csv.DictReader(open(tmp_path / "run" / "learning_curve.csv")))
    assert len(rows) >= trials_at_kill
    assert [int(r["actions"]) for r in rows] == sorted(int(r["actions"]) for r in rows)
    # the seed after the kill is a new training seed, not a replay of a finished trial
    assert len({r["seed"] for r in rows}) == len(rows)


def test_resume_refuses_changed_network(tmp_path):
    kw = dict(run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck", progress_bar=False)
    with pytest.raises(Killed):
        SpotQTrainer("stack", smoke(train_actions=5), world_factory=killing_factory(2), **kw).run()
    with pytest.raises(RuntimeError, match="trunk_width"):
        SpotQTrainer("stack", smoke(train_actions=5, trunk_width=4), **kw).load_resume()


def test_seeds_and_schedule():
    prof = load_profile("cpu")
    tests = {prof.eval.seed_base + 1000 * f + i for f in range(4) for i in range(prof.eval.trials)}
    demos = {prof.eval.demo_seed_base + i for i in range(1000)}
    train = {train_seed(t, i) for t in ("stack", "row", "unstack", "vertical_square") for i in range(50000)}
    val = set(val_seeds("stack", prof)) | set(val_seeds("vertical_square", prof))
    assert not (train & tests) and not (train & val) and not (val & tests) and not (train & demos)
    assert len(val_seeds("row", prof)) == prof.spotq.eval_trials
    assert epsilon(0, 0.9992) == 0.5 and epsilon(10**6, 0.9992) == 0.01
    assert epsilon(1000, 0.9992) == pytest.approx(0.5 * 0.9992 ** 1000)


def test_cli(tmp_path, capsys):
    opts, over = parse_args(["task=unstack", "profile=smoke", "spotq.train_actions=3", "world.max_trial_actions=4"])
    assert opts["task"] == "unstack" and over == {"spotq": {"train_actions": 3}, "world": {"max_trial_actions": 4}}
    with pytest.raises(SystemExit, match="valid: stack, row, unstack, vertical_square"):
        pretrain_main(["task=stak", "profile=smoke"])
    with pytest.raises(SystemExit, match="valid: cpu, paper, smoke"):
        pretrain_main(["task=stack", "profile=laptop"])
    with pytest.raises(SystemExit, match="train_actons"):
        pretrain_main(["task=stack", "profile=smoke", "spotq.train_actons=3"])
    with pytest.raises(SystemExit, match="valid keys"):
        pretrain_main(["tsk=stack"])
    out = pretrain_main(["task=unstack", "profile=smoke", "spotq.train_actions=3", f"run_dir={tmp_path}/r",
                         f"checkpoint_dir={tmp_path}/c", "progress_bar=false"])
    assert out[0]["actions"] == 3 and (tmp_path / "c" / "smoke" / "spotq-unstack-s0.pt").exists()
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["task"] == "unstack"


def test_ships_the_better_validated_snapshot(tmp_path, monkeypatch):
    prof = smoke(train_actions=6, eval_every_actions=3)
    trainer = SpotQTrainer("stack", prof, run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck",
                           progress_bar=False)
    calls = []

    def fake_validate(state_dict=None):  # snapshot at action 3 scores 1.0, the final weights 0.0
        calls.append(trainer.c.actions)
        return {"success_rate": 1.0 if trainer.c.actions == 3 else 0.0, "n": 1, "successes": 0, "actions": 8}
    monkeypatch.setattr(trainer, "validate", fake_validate)
    meta = trainer.run()
    assert calls == [3, 6]
    assert meta["selected"] == "snapshot@3" and meta["success_rate"] == 1.0 and meta["final_success_rate"] == 0.0
    shipped = torch.load(tmp_path / "ck" / "smoke" / "spotq-stack-s0.pt", weights_only=True)["state_dict"]
    snap = trainer.best["state_dict"]
    assert all(torch.equal(shipped[k], snap[k]) for k in snap)
    final = trainer.net.state_dict()
    assert any(not torch.equal(shipped[k], final[k]) for k in snap)


def test_training_seeds_change_init_and_scenes_but_not_validation(tmp_path):
    prof = smoke()
    a = SpotQTrainer("stack", prof, run_dir=tmp_path / "a", checkpoint_dir=tmp_path / "ck", progress_bar=False)
    b = SpotQTrainer("stack", prof, run_dir=tmp_path / "b", checkpoint_dir=tmp_path / "ck", progress_bar=False,
                     seed=1)
    sa, sb = a.net.state_dict(), b.net.state_dict()
    assert any(not torch.equal(sa[k], sb[k]) for k in sa if sa[k].is_floating_point())
    assert train_seed("stack", 0, 0) != train_seed("stack", 0, 1)
    assert {train_seed(t, i, s) for t in ("stack", "row") for i in (0, 5) for s in (0, 1, 2)}.__len__() == 12
    assert b.shipped_path.name == "spotq-stack-s1.pt" and a.shipped_path.name == "spotq-stack-s0.pt"
    assert val_seeds("stack", prof) == val_seeds("stack", prof)       # validation: no seed argument at all
    with pytest.raises(ValueError, match="seed"):
        SpotQTrainer("stack", prof, run_dir=tmp_path / "c", seed=-1)


def test_same_seed_gives_an_identical_short_run(tmp_path):
    metas = []
    for name in ("x", "y"):
        tr = SpotQTrainer("row", smoke(train_actions=5), run_dir=tmp_path / name, checkpoint_dir=tmp_path / name,
                          progress_bar=False, seed=2)
        metas.append((tr.run(), tr.net.state_dict()))
    (m1, s1), (m2, s2) = metas
    assert m1["sha256"] == m2["sha256"] and m1["seed"] == 2
    assert all(torch.equal(s1[k], s2[k]) for k in s1)


def test_snapshot_rank_prefers_success_then_fewer_actions():
    rank = SpotQTrainer._rank
    assert rank({"success_rate": 0.6, "actions": 300}) > rank({"success_rate": 0.5, "actions": 100})
    assert rank({"success_rate": 0.5, "actions": 100}) > rank({"success_rate": 0.5, "actions": 140})
