"""The original trainer's reload rule (ssr.methods.spotq.reload) and the validation schedule."""
from __future__ import annotations

import dataclasses
import json

import pytest
import torch

from ssr.core.config import load_profile
from ssr.methods.spotq import reload as rl
from ssr.methods.spotq.reload import DeclineWatch, declined


# ---------------------------------------------------------------- the rule on hand-built rates
@pytest.mark.parametrize("best, current, want", [
    ({"trial": 0.9, "grasp": 0.9, "place": 0.9}, {"trial": 0.8, "grasp": 0.8, "place": 0.8}, []),
    # trial: (0.9 - 0.1) * 0.9 = 0.72 > 0.70 fires; 0.73 does not
    ({"trial": 0.9}, {"trial": 0.70}, ["trial"]),
    ({"trial": 0.9}, {"trial": 0.73}, []),
    # grasp/place: (0.9 - 0.1) * 0.6 = 0.48
    ({"grasp": 0.9, "place": 0.9}, {"grasp": 0.47, "place": 0.49}, ["grasp"]),
    ({"grasp": 0.9, "place": 0.9}, {"grasp": 0.49, "place": 0.40}, ["place"]),
    # a best at or below the margin can never decline
    ({"trial": 0.1, "grasp": 0.05}, {"trial": 0.0, "grasp": 0.0}, []),
    # a rate without a full window (missing) never counts
    ({"trial": 1.0, "grasp": 1.0}, {"grasp": 0.2}, ["grasp"]),
    ({"trial": 1.0}, {}, []),
])
def test_declined_on_hand_built_rates(best, current, want):
    assert declined(best, current) == want


def test_watch_needs_full_windows_and_the_first_1000_actions():
    w = DeclineWatch()
    for _ in range(rl.PRIMITIVE_WINDOW - 1):
        w.record("grasp", True)
    assert w.current() == {} and w.best == {}          # window not full: no rate yet
    w.record("grasp", True)
    assert w.best == {"grasp": 1.0}
    for _ in range(rl.PRIMITIVE_WINDOW):
        w.record("grasp", False)                        # collapse to 0
    assert w.check(rl.RELOAD_AFTER_ACTIONS - 1) == []   # too early
    assert w.check(rl.RELOAD_AFTER_ACTIONS) == ["grasp"]
    w.after_reload()
    assert w.check(5000) == [] and w.best == {"grasp": 1.0}   # judged again only on new actions


def test_watch_flags_a_new_best_trial_rate_and_round_trips():
    w = DeclineWatch()
    for s in [True] * rl.TRIAL_WINDOW:
        w.record("trial", s)
    assert w.new_best_trial and w.best["trial"] == 1.0
    w.new_best_trial = False
    w.record("trial", False)                            # 0.95 < 1.0: no new best
    assert not w.new_best_trial
    w2 = DeclineWatch()
    w2.load_state_dict(json.loads(json.dumps(w.state_dict())))
    assert w2.current() == w.current() and w2.best == w.best


# ---------------------------------------------------------------- the validation schedule
def test_validation_schedule_densifies_near_the_end():
    from ssr.methods.spotq.trainer import validation_due

    cfg = dataclasses.replace(load_profile("cpu").spotq, train_actions=20000, eval_every_actions=4000,
                              eval_dense_from=0.6)
    due = [a for a in range(1, 20001) if validation_due(a, cfg)]
    assert due == [4000, 8000, 12000, 14000, 16000, 18000]    # the final one is ship()'s
    assert not any(validation_due(a, dataclasses.replace(cfg, eval_every_actions=0)) for a in range(1, 100))


def test_validation_seeds_are_disjoint_from_test_and_demo_seeds():
    from ssr.core.config import TASKS
    from ssr.methods.spotq.trainer import train_seed, val_seeds

    prof = load_profile("cpu", {"spotq": {"eval_trials": 60}})
    ev = prof.eval
    val = {s for t in TASKS for s in val_seeds(t, prof)}
    test = {ev.seed_base + 1000 * f + k for f in range(len(TASKS)) for k in range(1000)}
    demo = {ev.demo_seed_base + 1000 * f + k for f in range(len(TASKS)) for k in range(1000)}
    train = {train_seed(t, i, s) for t in TASKS for i in range(0, 100000, 997) for s in range(3)}
    assert len(val) == 60 * len(TASKS)
    assert not val & test and not val & demo and not val & train


# ---------------------------------------------------------------- a forced decline in training
def _faking_factory(good_actions: int):
    """A real smoke world whose first ``good_actions`` grasps report success and every later one
    failure: the running grasp rate collapses, so the reload rule must fire."""
    env = pytest.importorskip("ssr.world.env")

    def make(task, profile):
        world = env.BlockWorld(task, profile)
        real_step, calls = world.step, [0]

        def step(action):
            res = real_step(action)
            calls[0] += 1
            if res.grasp_success is not None:
                res = dataclasses.replace(res, grasp_success=calls[0] <= good_actions)
            return res
        world.step = step
        return world
    return make


def _collapsing_trainer(tmp_path, monkeypatch, **spotq):
    """A 30-action smoke trainer whose grasp rate collapses after 4 actions, with windows of 1
    trial and 2 grasps / places and no 1000-action wait, so the reload rule can fire in a test."""
    pytest.importorskip("pybullet")
    from ssr.methods.spotq.trainer import SpotQTrainer

    monkeypatch.setattr(rl, "RELOAD_AFTER_ACTIONS", 0)
    monkeypatch.setattr(rl, "TRIAL_WINDOW", 1)
    monkeypatch.setattr(rl, "PRIMITIVE_WINDOW", 2)
    torch.set_num_threads(1)
    prof = load_profile("smoke", {"spotq": {"checkpoint_every_s": 0.0, "train_actions": 30, **spotq}})
    return SpotQTrainer("stack", prof, run_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ck",
                        progress_bar=False, world_factory=_faking_factory(good_actions=4))


@pytest.mark.slow
def test_a_forced_decline_reloads_the_best_snapshot_and_records_it(tmp_path, monkeypatch):
    trainer = _collapsing_trainer(tmp_path, monkeypatch)
    snapshots = []
    real = trainer._maybe_reload

    def spy():
        before = len(trainer.reloads)
        real()
        if len(trainer.reloads) > before:
            snapshots.append({k: v.clone() for k, v in trainer.net.state_dict().items()})
    monkeypatch.setattr(trainer, "_maybe_reload", spy)
    meta = trainer.run()
    assert meta["reloads"], "the collapse of the grasp rate must trigger a reload"
    event = meta["reloads"][0]
    assert "grasp" in event["declined"] and event["best"]["grasp"] == 1.0
    assert event["current"]["grasp"] < (1.0 - 0.1) * 0.6
    target = trainer.reload_target["state_dict"]
    assert all(torch.equal(snapshots[-1][k], target[k]) for k in target)     # the weights went back
    rows = (tmp_path / "run" / "learning_curve.csv").read_text().splitlines()
    assert "reload_to" in rows[0] and any(r.split(",")[-1] != "" for r in rows[1:])


@pytest.mark.slow
def test_reload_off_never_reloads(tmp_path, monkeypatch):
    meta = _collapsing_trainer(tmp_path, monkeypatch, reload_on_decline=False).run()
    assert meta["reloads"] == [] and meta["reload_on_decline"] is False
