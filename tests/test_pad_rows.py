"""jaxgpis.numerics.pad_rows: the fixed-size padding the prior fit and its gate use."""

import numpy as np
import pytest

from jaxgpis.numerics import pad_rows


@pytest.mark.parametrize(("k", "minimum", "size"), [(1, 16, 16), (16, 16, 16), (17, 16, 32),
                                                    (100, 512, 512), (600, 512, 1024)])  # fmt: skip
def test_sizes_rows_and_mask(k, minimum, size):
    P = np.arange(3 * k, dtype=np.float32).reshape(k, 3) + 1.0
    rows, valid = pad_rows(P, minimum)
    assert rows.shape == (size, 3) and rows.dtype == np.float32
    np.testing.assert_array_equal(rows[:k], P)
    np.testing.assert_array_equal(rows[k:], np.repeat(P[:1], size - k, 0))
    np.testing.assert_array_equal(valid, np.arange(size) < k)


def test_the_padding_repeats_the_first_valid_row_and_keeps_the_rows():
    P = np.array([[np.nan, 0.0, 0.0], [1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    rows, valid = pad_rows(P, 8, mask=[False, True, True])
    assert np.isnan(rows[0, 0])  # the rows of P as they are
    np.testing.assert_array_equal(rows[3:], np.tile([1.0, 2.0, 3.0], (5, 1)))
    np.testing.assert_array_equal(valid, [False, True, True] + [False] * 5)
    rows, valid = pad_rows(np.full((2, 3), np.nan), 4, mask=[False, False])
    np.testing.assert_array_equal(rows[2:], 0.0)  # no valid row: zeros
    assert not valid.any()
