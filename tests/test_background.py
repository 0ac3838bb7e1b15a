"""Background subtraction (thesis 3.4) against numpy."""

import numpy as np
import pytest
from naive_canny import naive_subtract

from throwcli.errors import ParameterError
from throwcli.stages.background import subtract_background


@pytest.mark.parametrize("offset", [(0, 0), (37, 11), (500 - 83, 400 - 57), (5, 400 - 57)])
def test_matches_numpy_and_clamps(offset):
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 256, (400, 500)).astype(np.uint8)
    sub = rng.integers(0, 256, (57, 83)).astype(np.uint8)
    out = subtract_background(sub, bg, *offset)
    ref = naive_subtract(sub, bg, *offset)
    np.testing.assert_array_equal(out, ref)
    # roughly half the differences are negative: those must be 0, never wrapped around
    x, y = offset
    neg = sub.astype(int) < bg[y : y + 57, x : x + 83]
    assert neg.mean() > 0.3
    assert np.all(out[neg] == 0)


def test_offsets_select_the_right_window():
    bg = np.zeros((20, 30), np.uint8)
    bg[7, 12] = 200  # the background pixel under subimage (col 2, row 3) at offset (10, 4)
    sub = np.full((5, 6), 150, np.uint8)
    out = subtract_background(sub, bg, 10, 4)
    expected = np.full((5, 6), 150, np.uint8)
    expected[3, 2] = 0
    np.testing.assert_array_equal(out, expected)


def test_in_place_and_out():
    rng = np.random.default_rng(2)
    bg = rng.integers(0, 256, (40, 40)).astype(np.uint8)
    sub = rng.integers(0, 256, (10, 12)).astype(np.uint8)
    ref = naive_subtract(sub, bg, 3, 4)
    out = np.empty_like(sub)
    assert subtract_background(sub, bg, 3, 4, out=out) is out
    np.testing.assert_array_equal(out, ref)
    subtract_background(sub, bg, 3, 4, out=sub)
    np.testing.assert_array_equal(sub, ref)


@pytest.mark.parametrize(
    "offset", [(-1, 0), (0, -1), (500 - 82, 0), (0, 400 - 56), (10_000, 10_000), (1.5, 0)]
)
def test_offsets_outside_raise(offset):
    bg = np.zeros((400, 500), np.uint8)
    sub = np.zeros((57, 83), np.uint8)
    with pytest.raises(ParameterError, match="offset|integer") as err:
        subtract_background(sub, bg, *offset)
    assert err.value.param == "offsets"


def test_bad_arrays_raise():
    bg = np.zeros((40, 40), np.uint8)
    with pytest.raises(ValueError, match="uint8"):
        subtract_background(np.zeros((4, 4), np.float32), bg, 0, 0)
    with pytest.raises(ValueError, match="2-D"):
        subtract_background(np.zeros((4, 4, 3), np.uint8), bg, 0, 0)
    with pytest.raises(ValueError, match="out"):
        subtract_background(np.zeros((4, 4), np.uint8), bg, 0, 0, out=np.zeros((3, 3), np.uint8))
