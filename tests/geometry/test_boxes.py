import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vk.geometry.boxes import Box, ObstacleSet, b_from_box, box_from_b, reexpress_b, signed_distance

vec = st.tuples(*[st.floats(-5, 5)] * 3).map(np.array)


def test_b_order_and_conversion():
    box = Box([-1.0, -2.0, -3.0], [4.0, 5.0, 6.0])
    b = b_from_box(box, [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(b, [-2.0, 3.0, -3.0, 4.0, -4.0, 5.0])
    assert box_from_b([1.0, 1.0, 1.0], b) == box


@given(vec, vec, st.tuples(*[st.floats(0.1, 3)] * 6).map(np.array))
def test_reexpressed_b_describes_the_same_box(p_from, p_to, mags):
    b = mags * np.array([-1, 1, -1, 1, -1, 1])
    box = box_from_b(p_from, b)
    b_to = reexpress_b(b, p_from, p_to)
    again = box_from_b(p_to, b_to)
    np.testing.assert_allclose(again.lo, box.lo, atol=1e-12)
    np.testing.assert_allclose(again.hi, box.hi, atol=1e-12)


def test_overlap_is_open_interior():
    a = Box([0, 0, 0], [1, 1, 1])
    assert a.overlaps(Box([0.5, 0.5, 0.5], [2, 2, 2]))
    assert not a.overlaps(Box([1, 0, 0], [2, 1, 1]))  # shares a face only
    assert not a.overlaps(Box([1.1, 0, 0], [2, 1, 1]))
    assert a.overlaps(Box([0.2, 0.2, 0.2], [0.3, 0.3, 0.3]))  # inside


def test_erosion_and_emptiness():
    box = Box([0, 0, 0], [2, 4, 6])
    e = box.eroded(0.5)
    np.testing.assert_array_equal(e.lo, [0.5, 0.5, 0.5])
    np.testing.assert_array_equal(e.hi, [1.5, 3.5, 5.5])
    assert e.volume == pytest.approx(1 * 3 * 5)
    assert box.eroded(1.5).is_empty and box.eroded(1.5).volume == 0.0


def test_signed_distance_and_sphere_clearance():
    obs = ObstacleSet.from_specs([{"center": [0, 0, 0], "size": [2, 2, 2]}])
    assert obs.clearance([3, 0, 0])[0] == pytest.approx(2.0)
    assert obs.clearance([2, 2, 1], r=0.5)[0] == pytest.approx(np.sqrt(2) - 0.5)
    assert obs.clearance([0.5, 0, 0])[0] == pytest.approx(-0.5)  # inside: minus depth
    assert obs.clearance([1, 0, 0])[0] == 0.0
    assert obs.min_clearance([1.557, 0, 0], r=0.557) == pytest.approx(0.0, abs=1e-12)
    assert ObstacleSet(np.zeros((0, 3)), np.zeros((0, 3))).min_clearance([0, 0, 0]) == np.inf


@given(vec)
def test_signed_distance_sign_matches_containment(p):
    lo, hi = np.array([[-1.0, -2.0, 0.5]]), np.array([[1.0, 0.0, 2.0]])
    d = signed_distance(p, lo, hi)[0]
    inside = np.all(lo[0] < p) and np.all(p < hi[0])
    assert (d < 0) == inside


def test_invalid_boxes_rejected():
    with pytest.raises(ValueError, match="size must be > 0"):
        Box.from_center_size([0, 0, 0], [1, 0, 1])
    with pytest.raises(ValueError, match="finite"):
        Box([0, 0, np.nan], [1, 1, 1])
    with pytest.raises(ValueError, match="obstacle 1 has a side"):
        ObstacleSet([[0, 0, 0], [0, 0, 0]], [[1, 1, 1], [1, -1, 1]])
    with pytest.raises(ValueError, match="6 entries"):
        box_from_b([0, 0, 0], [1, 2, 3])


def test_boxes_are_immutable():
    box = Box([0, 0, 0], [1, 1, 1])
    with pytest.raises(ValueError):
        box.lo[0] = 5.0
    with pytest.raises(AttributeError):
        box.lo = np.zeros(3)


def test_box_distance_and_admits():
    obs = ObstacleSet([[1.0, 1.0, -1.0], [-3.0, -3.0, -3.0]], [[2.0, 2.0, 1.0], [-2.5, -2.5, -2.5]])
    box = Box([-0.5, -0.5, -0.5], [0.6, 0.2, 0.5])
    np.testing.assert_allclose(obs.box_distance(box), [np.hypot(0.4, 0.8), np.sqrt(3 * 2.0**2)])
    assert obs.box_distance(Box([0.0, 0.0, 0.0], [1.5, 1.5, 0.1]))[0] == 0.0  # overlapping
    r = 0.3
    # near obstacle 0's edge: the box overlaps it (the cube rule refuses), its erosion by r is
    # 0.25 sqrt(2) = 0.354 >= r from it (the sphere rule admits)
    edge = Box([-0.5, -0.5, -0.5], [1.05, 1.05, 0.5])
    assert not obs.admits(edge, r, "cube") and obs.admits(edge, r, "sphere")
    closer = Box([-0.5, -0.5, -0.5], [1.2, 1.2, 0.5])  # erosion 0.1 sqrt(2) < r from it
    assert not obs.admits(closer, r, "sphere")
    assert obs.admits(Box([0.9, 0.9, -0.1], [1.1, 1.1, 0.1]), r, "sphere")  # sides < 2r: no centre at all
    assert obs.admits(box, r, "cube") and obs.admits(box, r, "sphere")
    with pytest.raises(ValueError, match="shape"):
        obs.admits(box, r, "ball")
