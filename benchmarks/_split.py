import _common  # noqa: F401
import time, numpy as np
from pathlib import Path
from sqlalchemy import text
from app.db import session_scope
from app.blockstore import BlockStore
from app.catalog import current_profile
from app.mapping import profile_physics
from app.physics.dae import dae_curve
from app.physics.responses import SplitBlock
from app.precompute import load_response_set
from network import database_url, bridge_ids
url = database_url(); ids = bridge_ids(url)
with session_scope(url) as s:
    sid = s.execute(text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": ids[0]}).scalar_one()
    whole = load_response_set(session=s, set_id=sid)
    prof = profile_physics(current_profile(session=s, bridge_id=ids[0]))
    store = BlockStore(Path("/dev/shm/bfd-split"), 8 * 2**30, lambda: session_scope(url))
    stored = store.response_set(s, sid)
    store.ensure(s, sid, range(whole.grid.n_speeds))
nc = whole.layout.n_coarse
def split(b, q):
    m = b.moment
    if q:
        peak = np.abs(m[:, nc:]).max(axis=1); scale = np.where(peak > 0, peak / 32767, 1).astype(np.float32)
        fine = np.rint(m[:, nc:] / scale[:, None]).astype(np.int16)
    else:
        fine, scale = m[:, nc:], np.ones((m.shape[0], m.shape[2]), np.float32)
    return SplitBlock(b.speed_index, b.speed_kmh, np.ascontiguousarray(m[:, :nc]), np.ascontiguousarray(fine), scale, b.entry)
mk = lambda q: type(whole)(whole.grid, whole.layout, whole.m0_nm, whole.vehicle_name, whole.model_fingerprint, tuple(split(b, q) for b in whole.blocks))
sets = {"whole": whole, "split f32 in memory": mk(False), "split i16 in memory": mk(True), "store (mapped i16)": stored}
rng = np.random.default_rng(2); speeds = rng.uniform(60, 90, 1500)
times = {k: [] for k in sets}; names = list(sets)
for rs in sets.values(): dae_curve(rs, prof, 75.0)
for v in speeds:
    rng.shuffle(names)
    for n in names:
        t = time.perf_counter(); dae_curve(sets[n], prof, float(v)); times[n].append(time.perf_counter() - t)
for n, ts in times.items(): print(n, "median %.3f ms" % (1e3 * np.median(ts)))
