"""SPOT-Q safe-action masks on hand-built heightmaps."""
import numpy as np
import pytest

from ssr.methods.spotq.masks import action_mask, dilation_radius_px

PX = 64


def block_map(px=PX, rows=slice(20, 27), cols=slice(30, 37), h=0.05):
    height = np.zeros((px, px), np.float32)
    height[rows, cols] = h
    return height


def test_grasp_mask_is_block_dilated_3x3():
    m = action_mask(block_map(), "grasp", 0.05, PX)  # place dilation ignored for grasps
    expected = np.zeros((PX, PX), bool)
    expected[19:28, 29:38] = True
    assert m.dtype == bool and m.shape == (PX, PX)
    assert np.array_equal(m, expected)


def test_low_pixels_are_not_objects():
    height = block_map(h=0.015)  # below the 0.02 m object threshold: an empty table
    assert action_mask(height, "grasp", 0.0, PX).all()


def test_place_dilation_radius():
    # 0.05 m at 7 mm/px: kernel side ceil(7.14) = 8 px (original cv2 kernel), centred radius 4.
    assert dilation_radius_px(0.05, 64) == 4
    assert dilation_radius_px(0.05, 224) == 12   # the original's 25 x 25 kernel at 2 mm
    assert dilation_radius_px(0.0, 64) == 1
    m = action_mask(block_map(), "place", 0.05, PX)
    expected = np.zeros((PX, PX), bool)
    expected[20 - 4:27 + 4, 30 - 4:37 + 4] = True
    assert np.array_equal(m, expected)


def test_place_stack_dilation_zero_is_3x3():
    assert np.array_equal(action_mask(block_map(), "place", 0.0, PX), action_mask(block_map(), "grasp", None, PX))


def test_place_none_is_unmasked():
    assert action_mask(block_map(), "place", None, PX).all()


def test_empty_mask_falls_back_to_all_true():
    assert action_mask(np.zeros((PX, PX)), "place", 0.05, PX).all()
    assert action_mask(np.zeros((PX, PX)), "grasp", None, PX).all()


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="shape"):
        action_mask(np.zeros((10, 10)), "grasp", None, PX)
    with pytest.raises(ValueError, match="primitive"):
        action_mask(np.zeros((PX, PX)), "push", None, PX)
    with pytest.raises(ValueError, match=">= 0"):
        action_mask(block_map(), "place", -0.1, PX)
