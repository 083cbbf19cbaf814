"""/v1/block-store: what the answering process's block and history stores hold and have done
(admin), for operators sizing BFD_CACHE_BYTES and BFD_HISTORY_BYTES, and for the network
benchmark."""

from __future__ import annotations

import dataclasses
import os

from fastapi import APIRouter, Request

from app.api.deps import AdminKey
from app.api.schemas import BlockStoreOut
from app.store.blockstore import BlockStore

router = APIRouter(tags=["admin"])


@router.get(
    "/v1/block-store",
    response_model=BlockStoreOut,
    summary="The host's block cache and this API process's use of it",
    description="Each API process answers for itself (pid): with `--workers N`, ask until each has.",
)
def get_block_store(request: Request, _: AdminKey) -> BlockStoreOut:
    store: BlockStore = request.app.state.caches.blocks
    return BlockStoreOut(
        pid=os.getpid(),
        directory=None if store.directory is None else str(store.directory),
        max_bytes=store.max_bytes,
        directory_bytes=store.directory_bytes(),
        mapped_bytes=store.mapped_bytes,
        counts=dataclasses.asdict(store.counts),
        history_bytes=request.app.state.caches.histories.kept_bytes,
        history_counts=dataclasses.asdict(request.app.state.caches.histories.counts),
    )
