"""Segmentation: depth range, largest component, erosion (hand-made depth images); the scene: test_scene.py."""

import numpy as np
import pytest

from transfer4d.errors import InputError, ShapeError
from transfer4d.track.segment import (
    auto_depth_range,
    depth_continuous_components,
    largest_component,
    segment_frame,
)


def _scene():
    """48×64: a near box (1.0 m, 20×20 px), a small near speck (1.0 m, 2×2 px) and a far wall (3 m)."""
    d = np.full((48, 64), 3.0)
    d[10:30, 10:30] = 1.0
    d[40:42, 50:52] = 1.0
    return d


def test_depth_range_keeps_largest_component():
    m = segment_frame(_scene(), near_m=0.5, far_m=1.5, erode_px=0)
    assert m.sum() == 400
    assert m[10:30, 10:30].all()
    assert not m[40:42, 50:52].any()


def test_erosion_removes_border_ring():
    m = segment_frame(_scene(), near_m=0.5, far_m=1.5, erode_px=1)
    assert m.sum() == 18 * 18
    assert m[11:29, 11:29].all() and not m[10, 10:30].any()


def test_mask_overrides_depth_range_and_invalid_depth_is_dropped():
    d = _scene()
    d[15, 15] = 0.0
    mask = np.zeros(d.shape, bool)
    mask[0:5, 0:64] = True  # part of the wall
    m = segment_frame(d, mask=mask, erode_px=0)
    assert m.sum() == 5 * 64
    mask2 = np.zeros(d.shape, bool)
    mask2[10:30, 10:30] = True
    assert segment_frame(d, mask=mask2, erode_px=0).sum() == 399


def test_auto_range_picks_largest_depth_continuous_piece():
    d = _scene()
    d[:, :] = 0.0
    d[5:40, 5:60] = 2.0  # large object
    d[42:46, 0:4] = 4.0  # small far piece
    near, far = auto_depth_range(d, margin_m=0.05)
    assert near == pytest.approx(1.95) and far == pytest.approx(2.05)
    m = segment_frame(d, erode_px=0)
    assert m.sum() == 35 * 55


def test_depth_continuous_components_split_at_depth_steps():
    d = np.ones((10, 10))
    d[:, 5:] = 1.5
    lab = depth_continuous_components(d, d > 0, max_step_m=0.1)
    assert lab.max() == 2 and len(np.unique(lab[:, :5])) == 1 and lab[0, 0] != lab[0, 9]


def test_largest_component_fraction():
    m = np.zeros((10, 10), bool)
    m[0:5, 0:5] = True  # 25
    m[7:9, 7:9] = True  # 4
    assert largest_component(m).sum() == 25
    assert largest_component(m, fraction=0.1).sum() == 29
    assert largest_component(np.zeros((3, 3), bool)).sum() == 0


def test_errors():
    with pytest.raises(InputError):
        segment_frame(_scene(), near_m=2.0, far_m=1.0)
    with pytest.raises(InputError):
        auto_depth_range(np.zeros((4, 4)))
    with pytest.raises(ShapeError):
        segment_frame(np.zeros((4, 4, 1)))
    with pytest.raises(ShapeError):
        segment_frame(_scene(), mask=np.ones((3, 3), bool))


def test_grow_region_keeps_object_that_left_the_predicted_region():
    """A region only seeds the object when a grow region is given: the box is not cut at the region border,
    a separate near piece outside the region is not picked up, and the grow region still bounds it."""
    d = _scene()
    region = np.zeros((48, 64), dtype=bool)
    region[5:25, 5:18] = True  # overlaps the box's left part only
    cut = segment_frame(d, near_m=0.5, far_m=1.5, erode_px=0, region=region)
    assert cut.sum() == 15 * 8  # rows 10..24, cols 10..17
    grow = np.ones((48, 64), dtype=bool)
    whole = segment_frame(d, near_m=0.5, far_m=1.5, erode_px=0, region=region, grow_region=grow)
    assert whole.sum() == 400 and whole[10:30, 10:30].all()
    assert not whole[40:42, 50:52].any()  # the speck touches no seed
    grow[:, 25:] = False
    bounded = segment_frame(d, near_m=0.5, far_m=1.5, erode_px=0, region=region, grow_region=grow)
    assert bounded.sum() == 20 * 15
