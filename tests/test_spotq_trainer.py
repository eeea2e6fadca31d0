"""SPOT-Q training on the real world (smoke profile): the loss, shipping, kill-and-resume, the
``python -m ssr.pretrain`` Hydra app (checks, job expansion, a failing job, re-runs)."""
import csv
import json
import os

import numpy as np
import pytest
import torch

from conftest import compose, one_line_usage_error, run_cli

pytest.importorskip("pybullet")
env = pytest.importorskip("ssr.world.env")

from ssr.core.config import load_profile  # noqa: E402
from ssr.harness.sweeper import BadInput, job_list  # noqa: E402
from ssr.methods.spotq.loss import spotq_loss  # noqa: E402
from ssr.methods.spotq.policy import load_spotq  # noqa: E402
from ssr.methods.spotq.trainer import SpotQTrainer, epsilon, train_seed, val_seeds  # noqa: E402
from ssr.pretrain import APP, resolve, run_job  # noqa: E402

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


def test_loss_is_huber_at_the_action_plus_the_masked_argmax_term():
    q = torch.zeros(4, 4)
    q[1, 2], q[0, 0] = 3.0, 5.0                              # executed pixel (1, 2); unmasked argmax (0, 0)
    q.requires_grad_(True)
    allowed = np.ones((4, 4), bool)
    masked = allowed.copy()
    masked[0, 0] = False
    loss, pred = spotq_loss(q, 1, 2, 0.5, masked)
    assert pred.item() == 3.0 and loss.item() == 2.0 + 4.5  # Huber(3 - 0.5) = 2.5 - 0.5; Huber(5 - 0) = 4.5
    loss.backward()
    assert q.grad[1, 2] == 1.0 and q.grad[0, 0] == 1.0 and float(q.grad.abs().sum()) == 2.0
    assert spotq_loss(q, 1, 2, 0.5, allowed)[0].item() == 2.0             # argmax allowed: no extra term
    assert spotq_loss(q, 1, 2, 0.5, masked, masked_zero_term=False)[0].item() == 2.0
    assert spotq_loss(q, 1, 2, 2.9, allowed)[0].item() == pytest.approx(0.5 * 0.1 ** 2, rel=1e-5)  # quadratic in 1


@pytest.mark.parametrize("argv,want", [
    (["task=stak"], "error: unknown task 'stak'; valid: stack, row, unstack, vertical_square, all"),
    (["task=glob(x*)"], "error: task=glob(x*) matches no task"),
    (["profile=laptop"], "error: unknown profile 'laptop'; valid: cpu, grid48, grid64r16, grid96, paper, smoke"),
    (["profile=smoke", "profile.spotq.train_actons=3"], "Key 'train_actons' not in 'SpotQCfg'"),
    (["spotq.train_actions=3"], "error: Could not override 'spotq.train_actions': Key 'spotq' not in 'PretrainCfg'"),
    (["tsk=stack"], "Key 'tsk' not in 'PretrainCfg'; see `python -m ssr.pretrain --help`"),
    (["seed=x"], "Value 'x' of type 'str' could not be converted to Integer"),
])
def test_cli_names_and_keys_are_checked_in_one_line(capsys, argv, want):
    assert want in one_line_usage_error(APP, argv, capsys)


@pytest.mark.parametrize("override,want", [
    ("+foo=1", "unknown key(s) foo; see `python -m ssr.pretrain --help` for the keys"),
    ("seed=-1", "seed=-1: training seeds are >= 0"),
    ("profile.world.heightmap_px=12", "profile.world.heightmap_px=12: must be a multiple of 8 and >= 16"),
    ("profile.spotq.optimizer=rmsprop", "profile.spotq.optimizer='rmsprop'; valid: sgd, adam"),
    ("task.place_dilation_m=0.1", "task.place_dilation_m=0.1: task metadata comes from conf/task/stack.yaml"),
    ("device=tpu", "device='tpu'; valid: auto, cpu, cuda, cuda:N"),
    ("threads=-2", "threads=-2: give 1 or more torch threads per job"),
    ("run_dir={file}", "run_dir={file} is a file, not a folder"),
])
def test_bad_values_are_named_before_any_job_starts(tmp_path, override, want):
    file = tmp_path / "afile"
    file.write_text("")
    with pytest.raises(BadInput) as e:
        resolve(compose("pretrain", "profile=smoke", f"checkpoint_dir={tmp_path}/c", f"run_dir={tmp_path}/r",
                        override.format(file=file)))
    assert want.format(file=file) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow
def test_task_all_and_seeds_expand_to_jobs_with_their_own_run_dirs(tmp_path):
    def jobs(*args):
        return [j for batch in job_list([*args, "profile=smoke", f"run_dir={tmp_path}/r",
                                         f"checkpoint_dir={tmp_path}/c"], APP) for j in batch]

    checked = [resolve(compose("pretrain", *j)) for j in jobs("task=all", "seed=0,1")]
    assert [(j.task, j.seed) for j in checked] == [(t, s) for t in ("stack", "row", "unstack", "vertical_square")
                                                   for s in (0, 1)]
    assert [j.run_dir.relative_to(tmp_path).as_posix() for j in checked[:2]] == ["r/smoke/stack/s0", "r/smoke/stack/s1"]
    assert len({j.run_dir for j in checked}) == len({j.checkpoint for j in checked}) == 8
    assert checked[1].checkpoint == tmp_path / "c" / "smoke" / "spotq-stack-s1.pt"
    assert [j[0] for j in jobs("task=row,all,row")] == ["task=row", "task=stack", "task=unstack",
                                                         "task=vertical_square"]
    assert [j[0] for j in jobs("task=glob(*stack)")] == ["task=stack", "task=unstack"]
    assert [j[:2] for j in jobs("task=choice(unstack,row)", "seed=range(2)")] == [
        ["task=unstack", "seed=0"], ["task=unstack", "seed=1"], ["task=row", "seed=0"], ["task=row", "seed=1"]]
    assert compose("pretrain", "task=all").task.name == "all"     # --cfg job task=all shows it unexpanded
    with pytest.raises(BadInput, match="task=all reached a job"):
        resolve(compose("pretrain", "task=all", "profile=smoke", f"run_dir={tmp_path}/r",
                        f"checkpoint_dir={tmp_path}/c"))
    proc = run_cli("-m", "ssr.pretrain", "--cfg", "job", "task=row", "profile=smoke", "profile.spotq.train_actions=7",
                   timeout=300)
    assert proc.returncode == 0 and "name: row" in proc.stdout and "train_actions: 7" in proc.stdout, proc.stderr
    proc = run_cli("-m", "ssr.pretrain", "--help", timeout=300)
    assert proc.returncode == 0 and "task=stack,row,unstack,vertical_square,all" in proc.stdout, proc.stderr


@pytest.mark.slow
def test_cli_trains_lists_a_failed_job_and_does_not_retrain(tmp_path, capsys):
    """task=row,stack where row's resume file is corrupt: stack still trains and ships, row is
    listed at the end, exit 1; re-running stack finds it finished."""
    bad = tmp_path / "r" / "smoke" / "row" / "s0" / "resume.pt"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a resume file")
    args = ["profile=smoke", "profile.spotq.train_actions=3", f"run_dir={tmp_path}/r", f"checkpoint_dir={tmp_path}/c",
            "progress_bar=false"]
    proc = run_cli("-m", "ssr.pretrain", "task=row,stack", *args, f"hydra.sweep.dir={tmp_path}/h")
    errors = [x for x in proc.stderr.splitlines() if x.strip() and "pybullet build time" not in x]
    assert proc.returncode == 1 and errors[0] == "1 of 2 jobs failed (the others ran to the end):", proc.stderr
    assert errors[1].startswith(f"  row/s0: resume file {bad} is unreadable") and len(errors) == 2, proc.stderr
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    assert [(x["task"], x["seed"], x["actions"], x["profile"]) for x in lines] == [("stack", 0, 3, "smoke")]
    ckpt = tmp_path / "c" / "smoke" / "spotq-stack-s0.pt"
    side = json.loads(ckpt.with_suffix(".json").read_text())
    assert side["sha256"] == lines[0]["sha256"] and side["config"]["spotq"]["threads"] == 1   # profile.spotq.threads
    resume = tmp_path / "r" / "smoke" / "stack" / "s0" / "resume.pt"
    stamp = resume.stat().st_mtime_ns
    again = run_job(compose("pretrain", "task=stack", *args))     # the same command again: nothing to do
    assert again["sha256"] == side["sha256"] and resume.stat().st_mtime_ns == stamp
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["sha256"] == side["sha256"]
    assert os.path.getsize(bad) == len(b"not a resume file")     # a failed job's files are left alone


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


@pytest.mark.slow   # ~5 s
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
