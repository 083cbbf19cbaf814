import _common  # noqa: F401
import cProfile, pstats, numpy as np
from pathlib import Path
from sqlalchemy import text
from app.db import session_scope
from app.blockstore import BlockStore
from app.catalog import current_profile
from app.mapping import profile_physics
from app.physics.dae import dae_curve
from network import database_url, bridge_ids
url = database_url(); ids = bridge_ids(url)
with session_scope(url) as s:
    sid = s.execute(text("SELECT id FROM response_sets WHERE bridge_id = :b AND complete"), {"b": ids[0]}).scalar_one()
    prof = profile_physics(current_profile(session=s, bridge_id=ids[0]))
    store = BlockStore(Path("/dev/shm/bfd-prof2"), 8 * 2**30, lambda: session_scope(url))
    stored = store.response_set(s, sid)
    store.ensure(s, sid, range(stored.grid.n_speeds))
speeds = np.random.default_rng(1).uniform(60, 90, 1000)
dae_curve(stored, prof, 75.0)
pr = cProfile.Profile(); pr.enable()
for v in speeds: dae_curve(stored, prof, float(v))
pr.disable()
pstats.Stats(pr).sort_stats("tottime").print_stats(22)
