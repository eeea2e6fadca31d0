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


def _run(watch: DeclineWatch, p_of, n_actions: int = 20000, trial_len: int = 12, seed: int = 0,
         judge=None) -> list[int]:
    """Drive ``watch`` with a synthetic training run: every action a grasp that succeeds with
    probability 0.7, a trial ending after each action with probability 1 / trial_len and
    succeeding with probability ``p_of(action)``. Returns the actions at which the rule fired
    (judged at trial ends, as the trainer does); ``judge`` replaces ``watch.check``."""
    import numpy as np

    rng, fired = np.random.default_rng(seed), []
    for a in range(1, n_actions + 1):
        watch.record("grasp", rng.random() < 0.7, a)
        if rng.random() < 1 / trial_len:
            watch.record("trial", rng.random() < p_of(a), a)
            if (judge or watch.check)(a):
                fired.append(a)
                watch.after_reload(a)
    return fired


def _point_rule(watch: DeclineWatch):
    """The rule on point rates, with ``best`` the highest point rate of any window."""
    best: dict[str, float] = {}

    def judge(actions: int) -> list[str]:
        now = {k: s / n for k, (s, n) in watch.current().items()}
        for k, v in now.items():
            best[k] = max(best.get(k, -1.0), v)
        return declined(best, now) if actions >= rl.RELOAD_AFTER_ACTIONS else []
    return judge


@pytest.mark.parametrize("p, trial_len", [(0.3, 8), (0.5, 12), (0.5, 20), (0.8, 15)])
def test_a_stationary_success_rate_rarely_fires_the_rule(p, trial_len):
    """20k actions at a constant rate, 5 seeds: the bounds fire in at most a few runs (a lucky
    streak can set a high best: seed 0 at 0.5 / 20 once reached 18 of 19 and fired 11 times),
    while the same runs judged on point rates fire on noise 18-36 times each."""
    seeds = range(5)
    fired = sorted(len(_run(DeclineWatch(), lambda a: p, trial_len=trial_len, seed=s)) for s in seeds)
    point = [len(_run(w, lambda a: p, trial_len=trial_len, seed=s, judge=_point_rule(w)))
             for s in seeds for w in [DeclineWatch()]]
    assert fired[2] <= 1 and min(point) >= 15 and 5 * sum(fired) <= sum(point), (fired, point)


@pytest.mark.parametrize("before, after", [(0.9, 0.3), (0.75, 0.25), (0.7, 0.2)])
def test_a_collapse_fires_the_rule_within_1000_actions(before, after):
    for seed in range(3):
        fired = _run(DeclineWatch(), lambda a: before if a <= 8000 else after, n_actions=12000, seed=seed)
        assert fired and 8000 < fired[0] <= 9000, (seed, fired[:3])


def test_a_collapse_into_long_trials_fires_through_the_last_trials():
    """Trials of ~80 actions (5-7 a window): the trial rate reaches back to the last MIN_EVENTS
    trials, so a fall from 0.9 to 0.1 (unstack seed 2's 100-action loops) still fires."""
    for seed in range(3):
        w = DeclineWatch()
        fired = _run(w, lambda a: 0.9 if a <= 8000 else 0.1, n_actions=14000, trial_len=80, seed=seed)
        assert fired and 8000 < fired[0] <= 10000, (seed, fired[:3])


def test_the_trial_rate_reaches_back_only_when_the_window_is_short_of_trials():
    w = DeclineWatch()
    for k in range(rl.MIN_EVENTS):                       # 10 trials, 100 actions each: 5 a window
        w.record("trial", k % 2 == 0, 100 * (k + 1))
    assert w.counts()["trial"][1] < rl.MIN_EVENTS and w.current()["trial"] == (5, rl.MIN_EVENTS)
    w.record("trial", True, 1001)
    assert w.current()["trial"] == (5, rl.MIN_EVENTS)     # the newest 10: one success out, one in
    for a in range(1002, 1002 + rl.MIN_EVENTS):          # many short trials: the action window rules
        w.record("trial", False, a)
    assert w.current()["trial"] == (3, 16)                 # 700, 900 and 1001 of the 16 since 511
    w2 = DeclineWatch()
    w2.load_state_dict(json.loads(json.dumps(w.state_dict())))
    assert w2.current() == w.current() and list(w2.recent_trials) == list(w.recent_trials)
    old = {k: v for k, v in w.state_dict().items() if k != "recent_trials"}   # a state from before it
    w3 = DeclineWatch()
    w3.load_state_dict(old)
    assert list(w3.recent_trials) == list(w.recent_trials)
    w.after_reload(3000)
    assert not w.recent_trials and w.current() == {}


def test_reload_replay_names_the_first_firing(tmp_path, capsys):
    from ssr.bench import reload_replay

    curve = tmp_path / "spotq-unstack-s9.curve.csv"
    rows = [("actions", "success")] + [(80 * (t + 1), int(t < 100 or t % 10 == 0)) for t in range(175)]
    curve.write_text("".join(f"{a},{s}\n" for a, s in rows))
    fired = reload_replay.first_firing(curve)
    assert fired is not None and 8000 < fired <= 10000
    assert reload_replay.main([str(curve)]) == 0 and f"| {curve.name} | {fired:,} |" in capsys.readouterr().out
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n")
    assert reload_replay.main([str(tmp_path / "bad.csv")]) == 2 and "not a learning curve" in capsys.readouterr().err


def test_watch_needs_a_full_window_enough_events_and_the_first_1000_actions():
    w = DeclineWatch()
    for a in range(1, rl.WINDOW_ACTIONS):
        w.record("grasp", True, a)
    assert w.current() == {} and w.best == {}          # the window does not span 500 actions yet
    w.record("grasp", True, rl.WINDOW_ACTIONS)
    assert w.current() == {"grasp": (rl.WINDOW_ACTIONS, rl.WINDOW_ACTIONS)}
    assert 0.99 < w.best["grasp"] < 1.0                # the Wilson lower bound of 500 / 500
    for a in range(rl.WINDOW_ACTIONS + 1, 2 * rl.WINDOW_ACTIONS + 1):
        w.record("grasp", False, a)                    # collapse to 0: old events leave the window
    assert w.current() == {"grasp": (0, rl.WINDOW_ACTIONS)}
    assert w.check(rl.RELOAD_AFTER_ACTIONS - 1) == []   # too early
    assert w.check(rl.RELOAD_AFTER_ACTIONS) == ["grasp"]
    w.after_reload(rl.RELOAD_AFTER_ACTIONS)
    assert w.check(5000) == [] and w.best["grasp"] > 0.99   # judged again only on new actions
    for k in range(rl.MIN_EVENTS - 1):                  # a full window with too few trials
        w.record("trial", False, rl.RELOAD_AFTER_ACTIONS + 1 + k)
    for k in range(rl.MIN_EVENTS):
        w.record("grasp", True, rl.RELOAD_AFTER_ACTIONS + rl.WINDOW_ACTIONS - rl.MIN_EVENTS + 1 + k)
    assert "trial" not in w.current() and w.current()["grasp"] == (rl.MIN_EVENTS, rl.MIN_EVENTS)
    with pytest.raises(ValueError, match="unknown rate"):
        w.record("push", True, 1)


def test_watch_flags_a_new_best_trial_rate_and_round_trips():
    w = DeclineWatch()
    for a in range(1, rl.WINDOW_ACTIONS + 1):
        w.record("trial", a % 2 == 0, a)
    assert w.new_best_trial and w.best["trial"] < 0.5 < w.point_rates()["trial"] + 0.01
    w.new_best_trial = False
    w.record("trial", False, rl.WINDOW_ACTIONS + 1)    # a lower rate: no new best
    assert not w.new_best_trial
    w2 = DeclineWatch()
    w2.load_state_dict(json.loads(json.dumps(w.state_dict())))
    assert w2.current() == w.current() and w2.best == w.best and w2.since == w.since
    old = DeclineWatch()                                 # a state of the earlier 20-trial rule
    old.load_state_dict({"windows": {"trial": [True] * 20}, "best": {"trial": 1.0}})
    assert old.best == {} and old.current() == {}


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
    """A 30-action smoke trainer whose grasp rate collapses after 4 actions, with 4-action windows
    judged on point rates and no 1000-action wait, so the reload rule can fire in a test."""
    pytest.importorskip("pybullet")
    from ssr.methods.spotq.trainer import SpotQTrainer

    monkeypatch.setattr(rl, "RELOAD_AFTER_ACTIONS", 0)
    monkeypatch.setattr(rl, "WINDOW_ACTIONS", 4)
    monkeypatch.setattr(rl, "MIN_EVENTS", 1)
    monkeypatch.setattr(rl, "wilson", lambda k, n: (k / n, k / n))   # point rates: tiny windows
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
    assert "grasp" in event["declined"] and event["best_low"]["grasp"] == 1.0
    assert event["current_high"]["grasp"] < (1.0 - 0.1) * 0.6
    target = trainer.reload_target["state_dict"]
    assert all(torch.equal(snapshots[-1][k], target[k]) for k in target)     # the weights went back
    rows = (tmp_path / "run" / "learning_curve.csv").read_text().splitlines()
    assert "reload_to" in rows[0] and any(r.split(",")[-1] != "" for r in rows[1:])


@pytest.mark.slow
def test_reload_off_never_reloads(tmp_path, monkeypatch):
    meta = _collapsing_trainer(tmp_path, monkeypatch, reload_on_decline=False).run()
    assert meta["reloads"] == [] and meta["reload_on_decline"] is False
