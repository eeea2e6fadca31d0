"""Surprise-prioritised replay: eligibility, opposite-outcome sampling, surprise bias, persistence."""
import numpy as np
import pytest
import torch

from ssr.core.types import Action
from ssr.methods.spotq.replay import ReplayBuffer

PX = 8


def obs(v=0):
    return np.full((PX, PX, 3), v, np.uint8), np.full((PX, PX, 3), 0.01 * v, np.float32)


def add(buf, prim="grasp", success=False, label=0.0, predicted=0.0, trial=0, v=0):
    c, d = obs(v)
    return buf.add(c, d, Action(prim, 1, 2, 3), success, 0.0, label, predicted, trial)


def test_only_completed_trials_are_replayed():
    buf = ReplayBuffer(PX, 10)
    rng = np.random.default_rng(0)
    s = [add(buf, trial=0), add(buf, trial=0)]
    assert buf.sample("grasp", True, rng) is None
    buf.complete_trial(s, [0, 1], [5.0, 6.0])
    assert buf.sample("grasp", True, rng) in s
    assert buf.get(s[1])[3] == 6.0  # trial reward replaced the two-step label


def test_opposite_outcome_same_primitive():
    buf = ReplayBuffer(PX, 20)
    rng = np.random.default_rng(1)
    slots = [add(buf, "grasp", True), add(buf, "grasp", False), add(buf, "place", False), add(buf, "place", True)]
    buf.complete_trial(slots, list(range(4)), [1.0] * 4)
    picks = [buf.sample("grasp", True, rng) for _ in range(2000)]
    frac = np.mean([p == slots[1] for p in picks])
    assert 0.93 < frac < 0.99  # 0.95 from the filter, plus its share of the 5 % global draws
    picks = [buf.sample("place", False, rng) for _ in range(400)]
    assert np.mean([p == slots[3] for p in picks]) > 0.9


def test_fallback_to_all_when_no_opposite():
    buf = ReplayBuffer(PX, 5)
    rng = np.random.default_rng(2)
    s = [add(buf, "grasp", True)]
    buf.complete_trial(s, [0], [1.0])
    assert buf.sample("grasp", True, rng) == s[0]


def test_surprise_bias():
    buf = ReplayBuffer(PX, 10)
    rng = np.random.default_rng(3)
    s = [add(buf, label=1.0, predicted=1.0), add(buf, label=1.0, predicted=4.0)]  # surprise 0 and 3
    buf.complete_trial(s, [0, 1], [1.0, 1.0])
    picks = np.array([buf.sample("grasp", True, rng) for _ in range(4000)])
    # index round(u) with density 2u: P(most surprising) = P(u >= 0.5) = 0.75
    assert abs(np.mean(picks == s[1]) - 0.75) < 0.03
    buf.set_predicted(s[1], 1.0)
    buf.set_predicted(s[0], 9.0)
    picks = np.array([buf.sample("grasp", True, rng) for _ in range(1000)])
    assert np.mean(picks == s[0]) > 0.7


def test_ring_capacity_and_stale_trial_labels():
    buf = ReplayBuffer(PX, 3)
    slots = [add(buf, v=i) for i in range(5)]
    assert len(buf) == 3 and slots == [0, 1, 2, 0, 1]
    assert buf.get(0)[0][0, 0, 0] == 3  # overwritten by the 4th entry
    buf.complete_trial(slots[:2], [0, 1], [7.0, 7.0])  # entries 0 and 1 are gone: skipped
    assert not buf.f["complete"].any()
    with pytest.raises(IndexError):
        ReplayBuffer(PX, 3).get(0)


def test_compact_storage_and_state_roundtrip(tmp_path):
    buf = ReplayBuffer(PX, 4)
    c, d = obs(7)
    s = buf.add(c, d, Action("place", 3, 4, 5), True, 2.0, 2.5, 1.5, trial=9)
    assert buf.color.dtype == np.uint8 and buf.depth.dtype == np.float16
    torch.save(buf.state_dict(), tmp_path / "r.pt")
    back = ReplayBuffer.from_state_dict(torch.load(tmp_path / "r.pt", weights_only=True))
    c2, d2, a2, y2 = back.get(s)
    assert a2 == Action("place", 3, 4, 5) and y2 == 2.5 and np.array_equal(c2, c)
    np.testing.assert_allclose(d2, d, atol=1e-4)
    assert back.n_added == 1 and back.f["trial"][s] == 9 and back.f["success"][s]
