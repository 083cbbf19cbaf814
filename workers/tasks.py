"""The work a Dask worker does: one response-set block, from plain data to bytes.

Pure and deterministic: the same task gives the same bytes in any process, so a block recomputed
after a crash is the block that would have been stored.
"""

from __future__ import annotations

from threadpoolctl import threadpool_limits

from app.physics.beam import Bridge
from app.physics.presets import build_vehicle
from app.physics.response_codec import encode_block
from app.physics.responses import ResponseGrid, compute_block
from app.service.precompute import BlockTask


def compute_block_bytes(task: BlockTask) -> bytes:
    # many small matrix products: one BLAS thread per worker process (style.md), whatever the
    # worker's environment says
    with threadpool_limits(limits=1):
        block = compute_block(
            build_vehicle(task.vehicle_preset, task.vehicle_parameters),
            Bridge(**task.bridge),
            ResponseGrid(**task.grid),
            task.speed_index,
        )
    return encode_block(block)
