"""Bytes for response sets and their blocks: versioned, checksummed, refused when they cannot be read.

A block (one speed node) is ``b"BFDRB" | u16 version | u32 header length | header SHA-256 | header
JSON | payload`` and a set is ``b"BFDRS" | u16 version | u32 header length | header SHA-256 | header
JSON | block, block, ...``.  Each block header carries the SHA-256 of its payload; a set header
carries the grid, M0, the model fingerprint and the layout, which decoding checks for consistency
with the grid (sizes, orderings, the knots) before anything is allocated from it.  Codecs for the
moment arrays:

* ``float32``: as computed (the query computes in float32);
* ``int16``: per (damping node, column) scale ``max|x| / 32767``, so each column keeps 15 bits
  relative to its own largest value; the entry states stay float32 (they are 4 % of the bytes).

Decoding never trusts its input: wrong magic, unknown version, a shape that does not fit the
payload or a checksum mismatch raise `ResponseFormatError`, and nothing half-read is returned.
"""

from __future__ import annotations

import hashlib
import json
import struct
from typing import Any, Literal

import numpy as np

from app.physics.responses import (
    AnyBlock,
    ResponseBlock,
    ResponseGrid,
    ResponseLayout,
    ResponseSet,
    SplitBlock,
)

FORMAT_VERSION = 1
BLOCK_MAGIC = b"BFDRB"
SET_MAGIC = b"BFDRS"
_PREFIX = struct.Struct("<5sHI32s")
MAX_HEADER_BYTES = 16 * 2**20
Codec = Literal["float32", "int16"]
CODECS: tuple[Codec, ...] = ("float32", "int16")


class ResponseFormatError(ValueError):
    """Bytes that are not a response set or block this build can read."""


def _pack(magic: bytes, header: dict[str, Any], payload: bytes) -> bytes:
    head = json.dumps(header, separators=(",", ":"), sort_keys=True).encode()
    return _PREFIX.pack(magic, FORMAT_VERSION, len(head), hashlib.sha256(head).digest()) + head + payload


def _unpack(data: bytes, magic: bytes, what: str) -> tuple[dict[str, Any], memoryview, int]:
    view = memoryview(data)
    if len(view) < _PREFIX.size:
        raise ResponseFormatError(f"not a {what}: {len(view)} bytes is too short")
    tag, version, head_len, digest = _PREFIX.unpack_from(view)
    if tag != magic:
        raise ResponseFormatError(f"not a {what}: starts with {bytes(tag)!r}, expected {magic!r}")
    if version != FORMAT_VERSION:
        raise ResponseFormatError(
            f"{what} has format version {version}; this build reads version {FORMAT_VERSION}: recompute it"
        )
    end = _PREFIX.size + head_len
    if head_len > MAX_HEADER_BYTES or end > len(view):
        raise ResponseFormatError(f"truncated {what}: header needs {end} bytes, got {len(view)}")
    head = bytes(view[_PREFIX.size : end])
    if hashlib.sha256(head).digest() != digest:
        raise ResponseFormatError(f"{what} header checksum mismatch: the stored bytes are corrupted")
    try:
        header = json.loads(head)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ResponseFormatError(f"{what} header is not valid JSON: {type(exc).__name__}") from None
    if not isinstance(header, dict):
        raise ResponseFormatError(f"{what} header must be a JSON object")
    return header, view[end:], end


def encode_block(block: ResponseBlock, codec: Codec = "int16") -> bytes:
    """A block's bytes; ``int16`` is about half the size of ``float32`` (see benchmarks/README.md)."""
    if codec not in CODECS:
        raise ValueError(f"codec must be one of {CODECS}, got {codec!r}")
    moment = np.ascontiguousarray(block.moment, dtype=np.float32)
    entry = np.ascontiguousarray(block.entry, dtype=np.float32)
    if codec == "int16":
        peak = np.abs(moment).max(axis=1, keepdims=True)
        scale = np.where(peak > 0, peak / 32767.0, 1.0).astype(np.float32)
        q = np.rint(moment / scale).astype(np.int16)
        parts = [scale.tobytes(), q.tobytes(), entry.tobytes()]
    else:
        parts = [moment.tobytes(), entry.tobytes()]
    payload = b"".join(parts)
    header = {
        "kind": "block",
        "codec": codec,
        "speed_index": block.speed_index,
        "speed_kmh": block.speed_kmh,
        "moment_shape": list(moment.shape),
        "entry_shape": list(entry.shape),
        "sha256": hashlib.sha256(payload).hexdigest(),
    }
    return _pack(BLOCK_MAGIC, header, payload)


def _block_arrays(
    data: bytes, check_payload: bool
) -> tuple[int, float, np.ndarray | None, np.ndarray, np.ndarray]:
    """(speed index, speed, scale (P, 1, columns) or None, moment as stored (int16 or float32),
    entry): read-only views of one copy of the payload; `ResponseFormatError` for anything that
    cannot be trusted (see `decode_block`)."""
    header, payload, _ = _unpack(data, BLOCK_MAGIC, "response block")
    try:
        codec = header["codec"]
        mp, mr, mc = (int(n) for n in header["moment_shape"])
        ep, er, ec = (int(n) for n in header["entry_shape"])
        digest = str(header["sha256"])
        speed_index, speed_kmh = int(header["speed_index"]), float(header["speed_kmh"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ResponseFormatError(f"response block header is incomplete: {exc!r}") from None
    if codec not in CODECS:
        raise ResponseFormatError(f"response block codec {codec!r} is unknown; known: {CODECS}")
    n_moment, n_entry = mp * mr * mc, ep * er * ec
    sizes = [mp * mc * 4, n_moment * 2, n_entry * 4] if codec == "int16" else [n_moment * 4, n_entry * 4]
    if sum(sizes) != len(payload) or min(mp, mr, mc, ep, er, ec) < 0:
        raise ResponseFormatError(
            f"response block payload is {len(payload)} bytes, its shapes need {sum(sizes)}"
        )
    if check_payload and hashlib.sha256(payload).hexdigest() != digest:
        raise ResponseFormatError("response block checksum mismatch: the stored bytes are corrupted")
    raw = bytes(payload)
    if codec == "int16":
        scale = np.frombuffer(raw, np.float32, mp * mc, 0).reshape(mp, 1, mc)
        q = np.frombuffer(raw, np.int16, n_moment, sizes[0]).reshape(mp, mr, mc)
        entry = np.frombuffer(raw, np.float32, n_entry, sizes[0] + sizes[1]).reshape(ep, er, ec)
        return speed_index, speed_kmh, scale, q, entry
    moment = np.frombuffer(raw, np.float32, n_moment, 0).reshape(mp, mr, mc)
    entry = np.frombuffer(raw, np.float32, n_entry, sizes[0]).reshape(ep, er, ec)
    return speed_index, speed_kmh, None, moment, entry


def decode_block(data: bytes, *, check_payload: bool = True) -> ResponseBlock:
    """The block in ``data``; raises `ResponseFormatError` for anything it cannot trust.
    ``check_payload=False`` skips the payload's SHA-256 for a caller that has checked the whole of
    ``data`` against a digest of its own (the header's checksum and the sizes are still checked)."""
    speed_index, speed_kmh, scale, stored, entry = _block_arrays(data, check_payload)
    if scale is not None:
        moment = np.multiply(stored, scale, dtype=np.float32)  # one pass, no float64 or second copy
    else:
        moment = stored.copy()
    return ResponseBlock(speed_index, speed_kmh, moment, entry.copy())


def decode_split_block(data: bytes, n_coarse: int, *, check_payload: bool = True) -> SplitBlock:
    """The block in ``data`` as `SplitBlock`: its rows as stored (int16 with their scale, or
    float32 with ones), split at ``n_coarse`` into two row-major copies (as a block file holds
    them, so that both answer alike: `app.physics.rowdot`), nothing decoded; the entry states
    copied too (in the payload they follow the int16 rows at an offset that misaligns float32,
    which halved the speed of their product); refusals as `decode_block`."""
    speed_index, speed_kmh, scale, stored, entry = _block_arrays(data, check_payload)
    if not 0 < n_coarse <= stored.shape[1]:
        raise ResponseFormatError(f"response block has {stored.shape[1]} rows, not {n_coarse} coarse ones")
    scale2 = np.ones((stored.shape[0], stored.shape[2]), np.float32) if scale is None else scale[:, 0]
    by_row = stored.transpose(1, 0, 2)
    coarse, fine = (np.ascontiguousarray(a) for a in (by_row[:n_coarse], by_row[n_coarse:]))
    entry_by_ramp = np.ascontiguousarray(entry.transpose(1, 0, 2))
    return SplitBlock(speed_index, speed_kmh, coarse, fine, scale2, entry_by_ramp)


def set_header(rs: ResponseSet) -> dict[str, Any]:
    """Everything of a set but its blocks, as JSON-ready values."""
    lay = rs.layout
    return {
        "kind": "set",
        "grid": rs.grid.as_dict(),
        "m0_nm": rs.m0_nm,
        "vehicle_name": rs.vehicle_name,
        "model_fingerprint": rs.model_fingerprint,
        "layout": {
            "substeps": lay.substeps,
            "step_m": lay.step_m,
            "n_entry": lay.n_entry,
            "n_steps": lay.n_steps,
            "row_steps": lay.row_steps.tolist(),
            "in_window": lay.in_window.astype(int).tolist(),
            "ramp_x0_m": float(lay.ramp_x_m[0]),
            "ramp_dx_m": float(lay.ramp_x_m[1] - lay.ramp_x_m[0]) if lay.n_ramps > 1 else 0.1,
            "n_ramps": lay.n_ramps,
            "n_direct": lay.n_direct,
            "n_state": lay.n_state,
            "rigid_translation": lay.rigid_translation.tolist(),
            "n_coarse": lay.n_coarse,
        },
    }


def _check_layout(grid: ResponseGrid, h: dict[str, Any]) -> None:
    """The layout fields against each other and the grid, before anything is built from them."""

    def need(ok: bool, what: str) -> None:
        if not ok:
            raise ResponseFormatError(f"response set layout is inconsistent: {what}")

    n_rows, n_steps, n_entry = len(h["row_steps"]), int(h["n_steps"]), int(h["n_entry"])
    n_coarse, n_ramps, n_direct = int(h["n_coarse"]), int(h["n_ramps"]), int(h["n_direct"])
    need(int(h["substeps"]) == grid.substeps, "substeps differ from the grid's")
    need(abs(float(h["step_m"]) - 0.1 / grid.substeps) < 1e-12, "step_m is not 0.1 m / substeps")
    need(0 <= n_entry < n_steps <= 10**7, "n_entry and n_steps out of order")
    need(len(h["in_window"]) == n_rows and 0 < n_coarse <= n_rows, "row arrays of different lengths")
    steps = np.asarray(h["row_steps"], dtype=np.int64)
    need(bool(np.all((steps > n_entry) & (steps <= n_steps))), "rows outside the deck phase")
    need(
        bool(np.all(np.diff(steps[:n_coarse]) > 0) and np.all(np.diff(steps[n_coarse:]) > 0)),
        "rows not in step order within the coarse and fine groups",
    )
    need(abs(float(h["ramp_x0_m"]) - grid.start_x_m) < 1e-9, "ramps do not start at the approach")
    need(abs(float(h["ramp_dx_m"]) - 0.1) < 1e-12, "ramps are not 0.1 m apart")
    need(0 < n_direct <= n_ramps <= 10**6, "ramp counts out of range")
    need(len(h["rigid_translation"]) * 2 == int(h["n_state"]) <= 1000, "state size differs")


def response_set_from_header(header: dict[str, Any]) -> ResponseSet:
    """An empty set (no blocks) from `set_header`'s output."""
    try:
        grid = ResponseGrid(**header["grid"])
        h = header["layout"]
        _check_layout(grid, h)
        row_steps = np.asarray(h["row_steps"], dtype=np.intp)
        layout = ResponseLayout(
            substeps=int(h["substeps"]),
            step_m=float(h["step_m"]),
            n_entry=int(h["n_entry"]),
            n_steps=int(h["n_steps"]),
            row_steps=row_steps,
            row_front_x_m=grid.start_x_m + row_steps * float(h["step_m"]),
            in_window=np.asarray(h["in_window"], dtype=bool),
            ramp_x_m=float(h["ramp_x0_m"]) + float(h["ramp_dx_m"]) * np.arange(int(h["n_ramps"])),
            n_direct=int(h["n_direct"]),
            n_state=int(h["n_state"]),
            rigid_translation=np.asarray(h["rigid_translation"], dtype=float),
            n_coarse=int(h["n_coarse"]),
        )
        return ResponseSet(
            grid=grid,
            layout=layout,
            m0_nm=float(header["m0_nm"]),
            vehicle_name=str(header["vehicle_name"]),
            model_fingerprint=str(header["model_fingerprint"]),
            blocks=(None,) * grid.n_speeds,
        )
    except ResponseFormatError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ResponseFormatError(f"response set header is invalid: {exc!r}") from None


def check_block_fits(rs: ResponseSet, block: AnyBlock) -> None:
    """Refuse a block whose node or shapes do not belong to ``rs``."""
    lay, g = rs.layout, rs.grid
    if not 0 <= block.speed_index < g.n_speeds:
        raise ResponseFormatError(f"block speed index {block.speed_index} is outside 0..{g.n_speeds - 1}")
    expected = float(g.speed_nodes_kmh()[block.speed_index])
    if not abs(block.speed_kmh - expected) <= 1e-9 * expected:  # also refuses NaN
        raise ResponseFormatError(f"block speed {block.speed_kmh} km/h is not the set's node {expected} km/h")
    if isinstance(block, SplitBlock) and block.coarse.shape[0] != lay.n_coarse:
        raise ResponseFormatError(f"block has {block.coarse.shape[0]} coarse rows, the set {lay.n_coarse}")
    if block.moment_shape != (g.n_dampings, lay.n_rows, lay.n_columns) or block.entry.shape != (
        g.n_dampings,
        lay.n_ramps,
        lay.n_state,
    ):
        raise ResponseFormatError(
            f"block shapes {block.moment_shape} and {block.entry.shape} do not fit the set's layout"
        )


def encode_set(rs: ResponseSet, codec: Codec = "int16") -> bytes:
    """A complete or partial set; missing blocks are simply absent."""
    blocks = []
    for b in rs.blocks:
        if isinstance(b, SplitBlock):
            raise TypeError("a set read through a block store is encoded by the database, not here")
        if b is not None:
            blocks.append(encode_block(b, codec))
    header = set_header(rs) | {"block_bytes": [len(b) for b in blocks]}
    return _pack(SET_MAGIC, header, b"".join(blocks))


def decode_set(data: bytes) -> ResponseSet:
    """The set in ``data``, every block checked against its checksum and the set's layout."""
    header, payload, _ = _unpack(data, SET_MAGIC, "response set")
    rs = response_set_from_header(header)
    try:
        lengths = [int(n) for n in header["block_bytes"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise ResponseFormatError(f"response set header is invalid: {exc!r}") from None
    if sum(lengths) != len(payload) or min(lengths, default=0) < 0:
        raise ResponseFormatError(
            f"response set payload is {len(payload)} bytes, its blocks need {sum(lengths)}"
        )
    offset = 0
    for n in lengths:
        block = decode_block(bytes(payload[offset : offset + n]))
        offset += n
        check_block_fits(rs, block)
        if rs.blocks[block.speed_index] is not None:
            raise ResponseFormatError(f"response set holds speed node {block.speed_index} twice")
        rs = rs.with_block(block)
    return rs
