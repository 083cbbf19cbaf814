"""The compiled row sums (app.physics.rowdot) against numpy in float64, through both block kinds."""

import numpy as np
import pytest

from app.physics.response_codec import decode_block, decode_split_block, encode_block
from app.physics.responses import ResponseBlock


@pytest.mark.parametrize("codec", ["int16", "float32"])
def test_row_ranges_add_the_weighted_sums_of_both_block_kinds(codec):
    rng = np.random.default_rng(21)
    moment = (rng.normal(size=(3, 40, 13)) * rng.uniform(0.1, 10, size=(1, 1, 13))).astype(np.float32)
    stored = encode_block(ResponseBlock(0, 70.0, moment, np.zeros((3, 2, 2), np.float32)), codec)
    whole, split = decode_block(stored), decode_split_block(stored, 15)
    z = rng.normal(size=(3, 13)).astype(np.float32)
    starts, stops = np.array([0, 7, 15, 30]), np.array([4, 15, 21, 40])  # coarse, then fine ranges
    rows = np.concatenate([np.arange(a, b) for a, b in zip(starts, stops, strict=True)])
    expected = -0.37 * np.einsum("prc,pc->pr", whole.moment[:, rows].astype(np.float64), z)
    for block in (whole, split):
        out = np.full((3, 2 + len(rows)), 5.0)
        block.add_rows(starts, stops, z, -0.37, out, offset=2)
        np.testing.assert_array_equal(out[:, :2], 5.0)  # before the offset: untouched
        np.testing.assert_allclose(out[:, 2:] - 5.0, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())
    with pytest.raises(ValueError, match="straddles"):
        split.add_rows(np.array([10]), np.array([20]), z, 1.0, np.zeros((3, 10)))


def test_rows_that_are_not_c_contiguous_are_refused_not_summed_another_way():
    moment = np.zeros((3, 13, 40), np.float32).transpose(0, 2, 1)  # (3, 40, 13), strided
    block = ResponseBlock(0, 70.0, moment, np.zeros((3, 2, 2), np.float32))
    with pytest.raises(ValueError, match="C-contiguous"):
        block.rows_dot(slice(None), np.zeros((3, 13), np.float32))
