"""Geometric predicates (issue 13): each relation holds, fails, and scales its tolerance with size."""

from __future__ import annotations

import numpy as np
import pytest

from ashita.hierarchy import predicates as P


def box(center, extent):
    c, e = np.asarray(center, float), np.asarray(extent, float)
    return c - e / 2, c + e / 2


TABLE = box((0, 0, 0.375), (1.2, 0.8, 0.75))
CUP_ON = box((0.2, 0, 0.8), (0.08, 0.08, 0.1))  # bottom at 0.75: on the table top
CUP_FLOOR = box((2.0, 0, 0.05), (0.08, 0.08, 0.1))


def test_on_needs_contact_and_overlap():
    assert P.on(*CUP_ON, *TABLE) == pytest.approx(0.0)
    assert P.on(*CUP_FLOOR, *TABLE) < -5
    hovering = box((0.2, 0, 1.2), (0.08, 0.08, 0.1))
    assert P.on(*hovering, *TABLE) < -5


def test_on_tolerance_grows_with_the_object():
    # 8 cm above the top: too far for a cup, fine for a sofa-sized box
    cup = box((0.2, 0, 0.75 + 0.05 + 0.08), (0.08, 0.08, 0.1))
    big = box((0.0, 0, 0.75 + 0.25 + 0.08), (1.0, 0.8, 0.5))
    assert P.on(*cup, *TABLE) < P.on(*big, *TABLE)
    assert P.on(*big, *TABLE) > -0.5


def test_inside_and_with():
    cabinet = box((0, 0, 1.0), (0.8, 0.4, 0.8))
    plate = box((0, 0, 0.9), (0.25, 0.25, 0.03))
    assert P.inside(*plate, *cabinet) == pytest.approx(0.0)
    assert P.inside(*CUP_FLOOR, *cabinet) < -5
    assert P.with_(*cabinet, *plate) == pytest.approx(0.0)
    assert P.with_(*TABLE, *CUP_ON) == pytest.approx(0.0)


def test_above_and_under():
    lamp = box((0, 0, 2.2), (0.4, 0.4, 0.3))
    assert P.above(*lamp, *TABLE) == pytest.approx(0.0)
    assert P.under(*TABLE, *lamp) == pytest.approx(0.0)
    assert P.above(*TABLE, *lamp) < -5
    aside = box((3, 0, 2.2), (0.4, 0.4, 0.3))
    assert P.above(*aside, *TABLE) < -5


def test_near_ranks_by_gap():
    chair_close = box((0.9, 0, 0.45), (0.45, 0.45, 0.9))
    chair_far = box((3.0, 0, 0.45), (0.45, 0.45, 0.9))
    assert P.near(*chair_close, *TABLE) > P.near(*chair_far, *TABLE)
    assert P.near(*chair_close, *TABLE) > -0.5


def test_between_uses_the_segment():
    bed, wardrobe = box((0, 0, 0.3), (2, 1.6, 0.6)), box((4, 0, 1), (1, 0.6, 2))
    mid = box((2, 0.1, 0.3), (0.4, 0.4, 0.6))
    beyond = box((6, 0, 0.3), (0.4, 0.4, 0.6))
    off = box((2, 3, 0.3), (0.4, 0.4, 0.6))
    assert P.between(*mid, *bed, *wardrobe) > -0.05
    assert P.between(*beyond, *bed, *wardrobe) < -2
    assert P.between(*off, *bed, *wardrobe) < -2


def test_viewer_frame_left_right_behind_front():
    # Viewer at the origin looking along +y at a bed at (0, 3): +x is the viewer's right.
    viewer = np.zeros(3)
    bed = box((0, 3, 0.3), (1.6, 2.0, 0.6))
    right = box((1.3, 3, 0.3), (0.5, 0.5, 0.6))
    left = box((-1.3, 3, 0.3), (0.5, 0.5, 0.6))
    behind = box((0, 4.5, 0.3), (0.5, 0.5, 0.6))
    front = box((0, 1.5, 0.3), (0.5, 0.5, 0.6))
    assert P.left_of(*left, *bed, viewer) > P.left_of(*right, *bed, viewer)
    assert P.right_of(*right, *bed, viewer) > P.right_of(*left, *bed, viewer)
    assert P.behind(*behind, *bed, viewer) > P.behind(*front, *bed, viewer)
    assert P.in_front_of(*front, *bed, viewer) > P.in_front_of(*behind, *bed, viewer)


def test_relation_scores_shapes_and_errors():
    heads = (np.stack([CUP_ON[0], CUP_FLOOR[0]]), np.stack([CUP_ON[1], CUP_FLOOR[1]]))
    marks = (TABLE[0][None], TABLE[1][None])
    scores = P.relation_scores("on", heads, [marks])
    assert scores.shape == (2, 1) and scores[0, 0] > scores[1, 0]
    three = P.relation_scores("between", heads, [marks, marks])
    assert three.shape == (2, 1, 1)
    with pytest.raises(ValueError):
        P.relation_scores("left_of", heads, [marks])
    with pytest.raises(ValueError):
        P.relation_scores("inside-out", heads, [marks])
    assert np.all(P.relation_scores("near", heads, [marks]) >= -P.CAP)
