"""SPOT progress reward, two-step label and trial reward on hand-computed cases."""
import numpy as np
import pytest
import torch

from ssr.methods.spotq.rewards import action_outcome, change_detected, masked_max, trial_rewards, two_step_label


def test_trial_reward_perfect_stack():
    g = 0.65
    got = trial_rewards([1, 2, 2, 3, 3, 4], g)
    # by hand, backwards from R_future = 4 / 0.65
    r5 = 4 + 4.0              # 8
    r4 = 3 + g * r5           # 8.2
    r3 = 3 + g * r4           # 8.33
    r2 = 2 + g * r3           # 7.4145
    r1 = 2 + g * r2           # 6.819425
    r0 = 1 + g * r1           # 5.43262625
    np.testing.assert_allclose(got, [r0, r1, r2, r3, r4, r5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got, [5.43262625, 6.819425, 7.4145, 8.33, 8.2, 8.0], atol=1e-12)


def test_trial_reward_zero_stops_propagation():
    np.testing.assert_allclose(trial_rewards([1, 2, 0, 3, 4], 0.65), [2.3, 2.0, 0.0, 8.2, 8.0], atol=1e-12)
    assert trial_rewards([1, 2, 0], 0.65) == [2.3, 2.0, 0.0]
    assert trial_rewards([], 0.65) == []
    with pytest.raises(ValueError):
        trial_rewards([1.0], 0.0)


def test_progress_rewards():
    # grasp: progress after x 1 if the grasp held
    assert action_outcome("stack", "grasp", 2, 2, True).reward == 2.0
    assert action_outcome("stack", "grasp", 1, 1, True).success
    assert action_outcome("stack", "grasp", 2, 2, False).reward == 0.0
    # place: only when progress advanced
    assert action_outcome("stack", "place", 2, 3, None).reward == 3.0
    assert action_outcome("stack", "place", 2, 2, None).reward == 0.0
    assert not action_outcome("row", "place", 2, 2, None).success
    # a reversal gives 0 and is flagged
    o = action_outcome("stack", "grasp", 3, 2, True)
    assert o.reward == 0.0 and o.reversal and not o.success
    assert action_outcome("stack", "place", 2, 3, None, world_reversal=True).reward == 0.0
    # unstack: a grasp off the top raises progress by 1; a place that keeps progress succeeds
    assert action_outcome("unstack", "grasp", 1, 2, True).reward == 2.0
    o = action_outcome("unstack", "place", 2, 2, None)
    assert o.success and o.reward == 2.0 and not o.reversal
    # unstack topples: progress rises on a place, or by more than one on a grasp
    assert action_outcome("unstack", "place", 2, 4, None).reversal
    assert action_outcome("unstack", "grasp", 1, 3, True).reward == 0.0


def test_two_step_label():
    assert two_step_label(2.0, 3.0, 0.65, changed=True, success=True) == pytest.approx(2.0 + 0.65 * 3.0)
    assert two_step_label(0.0, 3.0, 0.65, changed=True, success=False) == pytest.approx(1.95)
    assert two_step_label(0.0, 3.0, 0.65, changed=False, success=False) == 0.0  # nothing happened
    assert two_step_label(0.0, None, 0.65, changed=True, success=False, terminal=True) == 0.0
    with pytest.raises(ValueError):
        two_step_label(1.0, None, 0.65, changed=True, success=True)


def test_masked_max_ignores_masked_pixels():
    q = torch.zeros(2, 4, 4)
    q[1, 0, 0] = 9.0   # masked out
    q[0, 2, 3] = 1.5
    mask = np.zeros((4, 4), bool)
    mask[2:, 2:] = True
    assert masked_max(q, mask) == 1.5
    with pytest.raises(ValueError):
        masked_max(q, np.zeros((4, 4), bool))


def test_change_detected():
    a = np.zeros((64, 64), np.float32)
    b = a.copy()
    b[:5, :5] = 0.05      # 25 px > 0.6 % of 4096
    assert change_detected(a, b)
    b = a.copy()
    b[:4, :4] = 0.005     # too small a change
    assert not change_detected(a, b)
