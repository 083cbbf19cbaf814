"""What checking a cold block file costs: `.venv/bin/python benchmarks/block_digest.py`.

A process that maps a block file it did not write checks the file once (app.store.blockstore).  It used
to check a CRC-32 that the file carried in its own header (anyone who could write the file could
write a matching CRC); it now checks the SHA-256 of the whole file against the digest the database
keeps.  Both read the file with read(), not through the mapping (the check must not make the
block resident in the process).  On a block file of the default grid's shapes (7 damping nodes,
919 rows of which 204 coarse, 221 columns, 500 ramps x 16 entry states: 3.0 MiB), in the system's
temporary directory and, where it has room, in a tmpfs (the default cache's place), the page cache
warm (the file was just written, as a second process of the host finds it), medians of
``--calls`` calls, prints:

* the old check: zlib's CRC-32 of the payload, in 1 MiB reads (the code it replaced, restated);
* the new check: `app.store.blockstore._file_sha256` of the whole file (pread, 1 MiB at a time);
* `map_block_file` whole with the check, and without it (a file this process has checked before).
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import argparse
import os
import shutil
import statistics
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np

from app.physics.responses import SplitBlock
from app.store.blockstore import _LENGTH, MAGIC, _align, _file_sha256, map_block_file, write_block_file
from app.store.cachedir import SHM

P, ROWS, COLUMNS, RAMPS, STATES, N_COARSE = 7, 919, 221, 500, 16, 204


def old_crc(path: Path, offset: int) -> int:
    """The CRC-32 check as it was (app/store/blockstore.py before the database's digest)."""
    crc = 0
    with open(path, "rb") as f:
        f.seek(offset)
        while chunk := f.read(1 << 20):
            crc = zlib.crc32(chunk, crc)
    return crc


def new_digest(path: Path) -> str:
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    try:
        return _file_sha256(fd)
    finally:
        os.close(fd)


def median_ms(f, calls: int) -> float:
    times = []
    for _ in range(calls):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def run(where: str, directory: Path, calls: int) -> None:
    rng = np.random.default_rng(5)
    block = SplitBlock(
        3,
        80.0,
        rng.integers(-32767, 32767, size=(N_COARSE, P, COLUMNS)).astype(np.int16),
        rng.integers(-32767, 32767, size=(ROWS - N_COARSE, P, COLUMNS)).astype(np.int16),
        rng.uniform(1e-5, 1e-4, size=(P, COLUMNS)).astype(np.float32),
        rng.normal(size=(RAMPS, P, STATES)).astype(np.float32),
    )
    path = directory / "s" / f"00003-{'ab' * 8}.blk"
    size, file_sha256 = write_block_file(path, "s", "ab" * 32, block)
    assert new_digest(path) == file_sha256
    with open(path, "rb") as f:
        (n,) = _LENGTH.unpack_from(f.read(len(MAGIC) + _LENGTH.size), len(MAGIC))
    payload_at = _align(len(MAGIC) + _LENGTH.size + n)
    print(f"{where} ({directory}): a block file of {size / 2**20:.2f} MiB, medians of {calls} calls")
    crc = median_ms(lambda: old_crc(path, payload_at), calls)
    sha = median_ms(lambda: new_digest(path), calls)
    print(f"  old check, CRC-32 of the payload:          {crc:6.2f} ms")
    print(f"  new check, SHA-256 of the whole file:      {sha:6.2f} ms")
    checked = median_ms(lambda: map_block_file(path, "s", 3, "ab" * 32, file_sha256), calls)
    print(f"  map_block_file with the check:             {checked:6.2f} ms")
    mapped = median_ms(
        lambda: map_block_file(path, "s", 3, "ab" * 32, file_sha256, checked_before=lambda _: True), calls
    )
    print(f"  map_block_file, checked before:            {mapped:6.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=50)
    args = parser.parse_args()
    places = [("temporary directory", None)]
    if SHM.is_dir() and os.access(SHM, os.W_OK):
        places.append(("tmpfs", SHM))
    with open("/proc/cpuinfo") as f:
        sha_ni = " sha_ni" in f.read()
    print(f"CPU with SHA instructions (sha_ni): {sha_ni}")
    for where, parent in places:
        directory = Path(tempfile.mkdtemp(prefix="bfd-digest-", dir=parent))
        try:
            run(where, directory, args.calls)
        finally:
            shutil.rmtree(directory, ignore_errors=True)


if __name__ == "__main__":
    main()
