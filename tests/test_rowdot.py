"""The compiled row sums (app.physics.rowdot) against numpy in float64, through both block kinds."""

import numpy as np
import pytest

from app.physics.response_codec import decode_block, decode_split_block, encode_block
from app.physics.responses import ResponseBlock
from app.physics.rowdot import vector_width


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
    # add_rows takes the vector for the rows as stored: a split int16 block's scale folded in
    for block, zs in ((whole, z), (split, np.multiply(split.scale, z, dtype=np.float32))):
        out = np.full((3, 2 + len(rows)), 5.0)
        block.add_rows(starts, stops, zs, -0.37, out, offset=2)
        np.testing.assert_array_equal(out[:, :2], 5.0)  # before the offset: untouched
        np.testing.assert_allclose(out[:, 2:] - 5.0, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())
    with pytest.raises(ValueError, match="straddles"):
        split.add_rows(np.array([10]), np.array([20]), z, 1.0, np.zeros((3, 10)))


def test_rows_that_are_not_c_contiguous_are_refused_not_summed_another_way():
    from app.physics.rowdot import add_rows

    strided = np.zeros((40, 13, 3), np.float32).transpose(0, 2, 1)  # (40 rows, 3 nodes, 13 columns)
    with pytest.raises(ValueError, match="C-contiguous"):
        add_rows(
            strided, np.zeros((3, 13), np.float32), 1.0, np.array([0]), np.array([5]), np.zeros((3, 5)), 0
        )
    # a block holds its rows row-major and contiguous whatever it was given (a transposed array)
    block = ResponseBlock(0, 70.0, strided.transpose(1, 0, 2), np.zeros((3, 2, 2), np.float32))
    assert block.by_row.flags.c_contiguous and block.by_row.shape == (40, 3, 13)


@pytest.mark.parametrize("codec", ["int16", "float32"])
def test_the_query_vector_is_one_entry_states_and_the_direct_ramps_times_the_rows_scale(codec):
    rng = np.random.default_rng(5)
    n_p, n_ramps, n_state, n_far, n_reached = 3, 20, 4, 12, 16
    entry = rng.normal(size=(n_p, n_ramps, n_state)).astype(np.float32)
    entry[:, n_reached:] = 0.0  # ramps no axle has reached at entry
    moment = rng.normal(size=(n_p, 6, 1 + n_state + n_ramps - n_far)).astype(np.float32)
    stored = encode_block(ResponseBlock(0, 70.0, moment, entry), codec)
    whole, split = decode_block(stored), decode_split_block(stored, 2)
    s = rng.normal(size=n_ramps).astype(np.float32)
    expected = np.concatenate(
        [
            np.ones((n_p, 1)),
            np.einsum("k,pkj->pj", s.astype(np.float64), entry),
            np.tile(s[n_far:], (n_p, 1)),
        ],
        axis=1,
    )
    np.testing.assert_allclose(whole.query_vector(s, n_far, n_reached), expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        split.query_vector(s, n_far, n_reached),
        expected * split.scale,
        rtol=1e-5,
        atol=1e-6 * split.scale.max(),
    )


def test_a_node_gives_the_same_bits_alone_and_in_a_stencil():
    from app.physics.responses import stencil_add_rows, stencil_vectors

    rng = np.random.default_rng(9)
    n_p, n_ramps, n_state, n_far = 3, 30, 4, 18
    blocks = []
    for k in range(4):
        moment = (rng.normal(size=(n_p, 25, 1 + n_state + n_ramps - n_far)) * (k + 1)).astype(np.float32)
        entry = rng.normal(size=(n_p, n_ramps, n_state)).astype(np.float32)
        stored = encode_block(ResponseBlock(k, 70.0 + k, moment, entry), "int16")
        blocks.append(decode_split_block(stored, 10))
    s = rng.normal(size=n_ramps).astype(np.float32)
    together = stencil_vectors(blocks, s, n_far, 26)
    starts, stops = np.array([0, 4, 12, 20]), np.array([3, 10, 16, 25])  # coarse, then fine rows
    n = int((stops - starts).sum())
    for k, block in enumerate(blocks):
        alone = stencil_vectors([block], s, n_far, 26)
        assert np.array_equal(alone[0], together[k])
        one_hot = np.zeros(4)
        one_hot[k] = 1.0
        in_stencil, by_itself = np.zeros((n_p, n)), np.zeros((n_p, n))
        stencil_add_rows(blocks, one_hot, together, starts, stops, in_stencil)
        block.add_rows(starts, stops, alone[0], 1.0, by_itself)
        assert np.array_equal(in_stencil, by_itself)


# encode_block, ResponseBlock -- all imported there already) ----


@pytest.mark.parametrize("codec", ["int16", "float32"])
@pytest.mark.parametrize("n_blocks", [2, 3, 4])
def test_a_stencil_reads_each_block_as_the_block_alone_would(codec, n_blocks):
    """`stencil_vectors` and `stencil_add_rows` (2-4 blocks, padded to four; whole and split
    blocks) against numpy per block: each node's vector is its own `query_vector` (the last reached
    ramp's entry states included, a split block's scale folded in), the rows are summed with the
    node's own weight (the pads' weights 0), coarse and fine ranges in their places, and a range
    across the coarse/fine cut is refused."""
    from app.physics.responses import stencil_add_rows, stencil_vectors

    rng = np.random.default_rng(31)
    n_p, n_ramps, n_state, n_far, n_reached, n_rows, n_coarse = 3, 20, 4, 12, 16, 30, 10
    n_cols = 1 + n_state + n_ramps - n_far
    stored, moments, entries = [], [], []
    for i in range(n_blocks):
        entry = rng.normal(size=(n_p, n_ramps, n_state)).astype(np.float32)
        entry[:, n_reached:] = 0.0  # ramps no axle has reached at entry
        moment = (rng.normal(size=(n_p, n_rows, n_cols)) * rng.uniform(0.1, 10, size=(1, 1, n_cols))).astype(
            np.float32
        )
        stored.append(encode_block(ResponseBlock(i, 70.0 + i, moment, entry), codec))
        entries.append(entry.astype(np.float64))
    moments = [decode_block(d).moment.astype(np.float64) for d in stored]  # the values as stored
    s = rng.normal(size=n_ramps).astype(np.float32)
    weights = rng.uniform(0.2, 1.0, size=n_blocks) * rng.choice([-1.0, 1.0], size=n_blocks)
    starts, stops = np.array([0, 4, 10, 22]), np.array([3, 10, 15, 30])  # coarse, then fine ranges
    rows = np.concatenate([np.arange(a, b) for a, b in zip(starts, stops, strict=True)])
    vectors = [  # [1, E^T s, s_direct] per node, float64
        np.concatenate(
            [
                np.ones((n_p, 1)),
                np.einsum("k,pkj->pj", s.astype(np.float64), e),
                np.tile(s[n_far:], (n_p, 1)),
            ],
            axis=1,
        )
        for e in entries
    ]
    expected = sum(
        w * np.einsum("prc,pc->pr", m[:, rows], v) for w, m, v in zip(weights, moments, vectors, strict=True)
    )
    for kind in ("whole", "split"):
        blocks = [decode_block(d) if kind == "whole" else decode_split_block(d, n_coarse) for d in stored]
        z = stencil_vectors(blocks, s, n_far, n_reached)
        # zeros after the columns, up to whole turns of the compiled column sum
        assert z.shape == (n_blocks, n_p, vector_width(n_cols)) and z.dtype == np.float32
        assert n_cols < vector_width(n_cols) and not z[:, :, n_cols:].any()
        for k, block in enumerate(blocks):
            scale = block.scale if kind == "split" else 1.0
            np.testing.assert_allclose(
                z[k, :, :n_cols], vectors[k] * scale, rtol=1e-5, atol=1e-6 * np.abs(vectors[k] * scale).max()
            )
        out = np.zeros((n_p, len(rows)))
        stencil_add_rows(blocks, weights, z, starts, stops, out)
        np.testing.assert_allclose(out, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max(), err_msg=kind)
        if kind == "split":
            with pytest.raises(ValueError, match="straddles"):
                stencil_add_rows(blocks, weights, z, np.array([n_coarse - 2]), np.array([n_coarse + 2]), out)


@pytest.mark.parametrize("codec", ["int16", "float32"])
def test_a_block_file_of_either_codec_maps_back_as_written(tmp_path, codec):
    """A split block of either codec (a float32 set's blocks are cached as files too) written and
    mapped back: the same arrays, of the same dtypes."""
    from app.store.blockstore import map_block_file, write_block_file

    rng = np.random.default_rng(12)
    moment = rng.normal(size=(3, 37, 14)).astype(np.float32)
    entry = rng.normal(size=(3, 21, 4)).astype(np.float32)
    split = decode_split_block(encode_block(ResponseBlock(2, 81.5, moment, entry), codec), 11)
    path = tmp_path / "s" / "00002.blk"
    _, file_sha256 = write_block_file(path, "s", "ab" * 32, split)
    back, _ = map_block_file(path, "s", 2, "ab" * 32, file_sha256)
    for name in ("coarse", "fine", "scale", "entry_by_ramp"):
        assert getattr(back, name).dtype == getattr(split, name).dtype
        np.testing.assert_array_equal(getattr(back, name), getattr(split, name))


@pytest.mark.parametrize("preset", ["harris2007-5axle", "quarter-car"])
def test_the_planned_block_file_is_the_written_ones_size_for_any_vehicle(tmp_path, preset):
    """Every array of a block file is padded to 64 bytes, the entry states too: a quarter car's
    (4 states) were 16 bytes short in the plan."""
    from app.physics.beam import Bridge
    from app.physics.presets import build_vehicle
    from app.physics.responses import ResponseGrid, SplitBlock, response_layout
    from app.store.blockstore import block_file_bytes, planned_file_bytes, write_block_file

    grid = ResponseGrid(n_speeds=3, n_dampings=3, approach_m=50.3)  # 603 ramps: entry bytes not 64-aligned
    lay = response_layout(build_vehicle(preset), Bridge(), grid)
    p, c = grid.n_dampings, lay.n_columns
    block = SplitBlock(
        0,
        float(grid.speed_nodes_kmh()[0]),
        np.zeros((lay.n_coarse, p, c), np.int16),
        np.zeros((lay.n_rows - lay.n_coarse, p, c), np.int16),
        np.ones((p, c), np.float32),
        np.zeros((lay.n_ramps, p, lay.n_state), np.float32),
    )
    size, _ = write_block_file(tmp_path / "b.blk", "s", "d", block)
    assert planned_file_bytes(lay, grid) == block_file_bytes(block) < size


def _assert_wide_sums(blocks, z, wide, starts, stops, rows, rel, of_largest=False) -> np.ndarray:
    """`add_rows` (the first block) and `add_stencil_rows` (all four) with the wide vector against
    numpy in float64 with the vector ``z`` of the rows' own width; the stencil's weights back."""
    from app.physics.rowdot import add_rows, add_stencil_rows

    n_p = z.shape[1]
    exact = [
        np.einsum("rpc,pc->pr", b[rows].astype(np.float64), zk.astype(np.float64))
        for b, zk in zip(blocks, z, strict=True)
    ]
    tol = rel * (max(np.abs(e).max() for e in exact) if of_largest else np.abs(exact[0]).max())
    out = np.zeros((n_p, len(rows)))
    add_rows(blocks[0], wide[0], 1.0, starts, stops, out, 0)
    np.testing.assert_allclose(out, exact[0], rtol=0, atol=tol)
    weights = np.array([0.25, -0.5, 1.0, 0.75])
    out = np.zeros((n_p, len(rows)))
    add_stencil_rows(blocks, wide, weights, starts, stops, out, 0)
    np.testing.assert_allclose(
        out, sum(w * e for w, e in zip(weights, exact, strict=True)), rtol=0, atol=4 * tol
    )
    return weights


@pytest.mark.parametrize("n_cols", [45, 64, 70])
def test_a_vector_with_zeros_after_the_columns_gives_the_rows_sums(n_cols):
    """A query vector `vector_width` wide (zeros after the columns): the sum of each damping node
    but a row's last reads on into the next node's columns, times those zeros; the sums are the
    rows' own (numpy, float64) in `add_rows` and `add_stencil_rows`, the next node's columns
    (extreme values here) add nothing, and a vector whose extra columns are not zero, or one
    narrower than the rows, is refused."""
    from app.physics.rowdot import add_rows, add_stencil_rows

    rng = np.random.default_rng(n_cols)
    n_rows, n_p = 9, 4
    blocks = [rng.integers(-32767, 32768, size=(n_rows, n_p, n_cols)).astype(np.int16) for _ in range(4)]
    for b in blocks:
        b[:, 1:, :8] = 32767  # the columns a node's sum reads past its own
    z = rng.standard_normal((4, n_p, n_cols)).astype(np.float32)
    wide = np.zeros((4, n_p, vector_width(n_cols)), dtype=np.float32)
    wide[:, :, :n_cols] = z
    starts, stops, rows = np.array([0, 5]), np.array([3, 9]), np.r_[0:3, 5:9]
    weights = _assert_wide_sums(blocks, z, wide, starts, stops, rows, 2e-6)
    if vector_width(n_cols) > n_cols:
        bad = wide.copy()
        bad[:, :, -1] = 1.0
        with pytest.raises(ValueError, match="must be zero"):
            add_rows(blocks[0], bad[0], 1.0, starts, stops, np.zeros((n_p, len(rows))), 0)
        with pytest.raises(ValueError, match="must be zero"):
            add_stencil_rows(blocks, bad, weights, starts, stops, np.zeros((n_p, len(rows))), 0)
    with pytest.raises(ValueError, match="columns"):
        add_rows(blocks[0], z[0, :, :-1], 1.0, starts, stops, np.zeros((n_p, len(rows))), 0)


def test_the_vector_width_is_the_columns_rounded_up_to_whole_turns_of_the_loop():
    """`vector_width`: the next multiple of `LANES` (32), a multiple itself unchanged."""
    assert [vector_width(n) for n in (1, 31, 32, 33, 64, 65, 221)] == [32, 32, 32, 64, 64, 96, 224]


@pytest.mark.parametrize("n_cols", [10, 12, 45])
def test_a_rows_sums_never_read_past_the_rows_array(n_cols):
    """The zeros after a vector's columns let a damping node's sum read on into the next node's
    columns, never past the rows' array (a block's fine rows end where its buffer, or a mapped
    file, may end): rows that are the start of a larger float32 array whose next rows are NaN give
    the rows' own sums (numpy, float64) in `add_rows` and `add_stencil_rows`, the last row read
    too.  The widths: 32 for 10 columns (more than two nodes' columns: each node reads its own),
    32 for 12 and 64 for 45 (within two: all but a row's last node read on)."""

    rng = np.random.default_rng(n_cols)
    n_rows, n_p = 5, 3
    blocks = []
    for _ in range(4):
        big = np.full((n_rows + 2, n_p, n_cols), np.nan, dtype=np.float32)
        big[:n_rows] = rng.standard_normal((n_rows, n_p, n_cols))
        blocks.append(big[:n_rows])  # C-contiguous, NaN right after it
    z = rng.standard_normal((4, n_p, n_cols)).astype(np.float32)
    wide = np.zeros((4, n_p, vector_width(n_cols)), dtype=np.float32)
    wide[:, :, :n_cols] = z
    starts, stops = np.array([0, 3]), np.array([2, n_rows])
    _assert_wide_sums(blocks, z, wide, starts, stops, np.r_[0:2, 3:n_rows], 1e-5, of_largest=True)


def test_a_nonzero_anywhere_after_a_vectors_columns_is_refused():
    """The check of a query vector's zeros looks at every damping node, every block of a stencil
    and every column after the rows' own, the first of them included (a node's sum multiplies it
    with the next node's first column): a single nonzero at any of those places is refused by
    `add_rows` and `add_stencil_rows`."""
    from app.physics.rowdot import add_rows, add_stencil_rows

    n_rows, n_p, n_cols = 3, 3, 45
    width = vector_width(n_cols)
    rows = [np.ones((n_rows, n_p, n_cols), np.int16) for _ in range(4)]
    starts, stops = np.array([0]), np.array([n_rows])
    for j in range(4):
        for p in range(n_p):
            for c in (n_cols, n_cols + 1, width - 2, width - 1):
                z = np.zeros((4, n_p, width), np.float32)
                z[j, p, c] = 1.0
                out = np.zeros((n_p, n_rows))
                with pytest.raises(ValueError, match="must be zero"):
                    add_stencil_rows(rows, z, np.ones(4), starts, stops, out, 0)
                if j == 0:
                    with pytest.raises(ValueError, match="must be zero"):
                        add_rows(rows[0], z[0], 1.0, starts, stops, out, 0)


@pytest.mark.parametrize("codec", ["int16", "float32"])
def test_ranges_that_end_or_start_at_the_cut_are_read_where_their_rows_are(codec):
    """A split block's row ranges against numpy (the decoded block's rows, float64), as the whole
    block reads them: coarse ranges ending at the last coarse row, fine ranges starting at the
    first fine row (a query's coarse-only and fine-only reads), both in one call, and none (nothing
    added); a range across the cut, by a single row either way, is refused."""
    rng = np.random.default_rng(41)
    n_p, n_rows, n_cols, n_coarse = 3, 40, 13, 15
    moment = rng.normal(size=(n_p, n_rows, n_cols)) * rng.uniform(0.1, 10, size=(1, 1, n_cols))
    entry = np.zeros((n_p, 2, 2), np.float32)
    stored = encode_block(ResponseBlock(0, 70.0, moment.astype(np.float32), entry), codec)
    whole, split = decode_block(stored), decode_split_block(stored, n_coarse)
    z = rng.normal(size=(n_p, n_cols)).astype(np.float32)
    for starts, stops in (
        ([0, 9], [4, 15]),
        ([14], [15]),
        ([15], [16]),
        ([15, 30], [21, 40]),
        ([16], [40]),
        ([3, 15], [15, 20]),
        ([], []),
    ):
        a, b = np.array(starts, dtype=np.int64), np.array(stops, dtype=np.int64)
        rows = np.array([r for i, j in zip(starts, stops, strict=True) for r in range(i, j)], dtype=np.int64)
        expected = np.einsum("prc,pc->pr", whole.moment[:, rows].astype(np.float64), z)
        for block, zb in ((whole, z), (split, np.multiply(split.scale, z, dtype=np.float32))):
            out = np.full((n_p, 1 + len(rows)), 5.0)
            block.add_rows(a, b, zb, 1.0, out, offset=1)
            np.testing.assert_array_equal(out[:, :1], 5.0)  # before the offset: untouched
            np.testing.assert_allclose(
                out[:, 1:] - 5.0, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max(initial=1.0)
            )
    for starts, stops in (([14], [16]), ([10], [16]), ([14], [20]), ([0, 14], [3, 16])):
        with pytest.raises(ValueError, match="straddles"):
            split.add_rows(np.array(starts), np.array(stops), z, 1.0, np.zeros((n_p, 10)))
