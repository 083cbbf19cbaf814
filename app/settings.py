"""Settings, read once from the environment (``BFD_*``), with refusals for unsafe production values."""

from __future__ import annotations

import hashlib
from functools import lru_cache
from typing import Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.keyhash import is_burned


class Settings(BaseSettings):
    """Every knob of the service; the README lists them with their defaults."""

    model_config = SettingsConfigDict(env_prefix="BFD_", extra="ignore")

    env: Literal["development", "production"] = "development"
    database_url: str = "sqlite:///bfd.sqlite3"
    admin_api_key: str | None = Field(default=None, repr=False)
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    # None: a LocalCluster in the worker process; else the address of a running scheduler
    dask_scheduler: str | None = None
    dask_workers: int = Field(default=2, ge=1, le=64)
    block_retries: int = Field(default=2, ge=0, le=10)
    # a running job whose worker has not reported for this long is taken over by another worker
    job_lease_s: float = Field(default=120.0, gt=0)
    worker_poll_s: float = Field(default=1.0, gt=0)
    # the jobs one `bfd worker` runs at once, their blocks queued together on the Dask cluster: a
    # job's last blocks, and its reads and writes around them, leave Dask workers idle that the next
    # job's blocks fill (benchmarks/fleet.py --only campaign measures it)
    worker_jobs: int = Field(default=2, ge=1, le=64)
    # the response blocks a host keeps for its queries: the block files of cache_dir, all
    # API processes together (and, apart, what each process maps); see app/store/blockstore.py.  The
    # directory defaults to one per database and user, in memory where it has room for
    # cache_bytes, else under the system's temporary directory; it is used only when no other
    # account can write or read it (app/store/cachedir.py)
    cache_bytes: int = Field(default=2 * 2**30, ge=0)
    cache_dir: str | None = None
    # what each API process keeps mapped of those files (its PSS share of the page cache)
    cache_mapped_bytes: int = Field(default=512 * 2**20, ge=0)
    # the stored profiles' histories each API process keeps (app/store/histories.py): 25.7 KB per speed
    # node of a default-grid set, so the default holds ~5000 nodes (130 bridges' 60-90 km/h sets)
    history_bytes: int = Field(default=128 * 2**20, ge=0)
    # a precompute request is refused (422) when its estimate exceeds these (app.service.precompute
    # check_budget) or the cache: the decoded set (the default grid's is 347 MiB), the memory of
    # computing one block (the default's 130 MiB) and the whole set on one core (the default's ~100 s)
    precompute_max_set_bytes: int = Field(default=2**30, ge=0)
    precompute_max_block_bytes: int = Field(default=512 * 2**20, ge=0)
    precompute_max_cpu_s: float = Field(default=1800.0, gt=0)
    # precompute jobs waiting to run (queued), per API key and all keys together: a request that
    # would queue more is refused (429 for the key's, 503 for all), one that never could with 422.
    # The key's bound holds one campaign of the most jobs (10,000); a default set is ~100 s of CPU
    job_queue_per_key: int = Field(default=10_000, ge=1, le=10_000_000)
    job_queue: int = Field(default=50_000, ge=1, le=10_000_000)
    database_timeout_s: float = Field(default=5.0, gt=0)
    # per API key and process; 0 turns the limit off
    rate_limit_per_s: float = Field(default=200.0, ge=0)
    rate_limit_burst: int = Field(default=400, ge=1)
    # a 429 is held back this long at most (never past its Retry-After), so a client that retries
    # at once costs little; 0 answers at once
    rate_limit_hold_s: float = Field(default=1.0, ge=0, le=30)
    # profile uploads (admin): 1 000 000 elevations (the most a profile may have) at full float
    # precision fit in 32 MiB
    max_body_bytes: int = Field(default=32 * 2**20, ge=1024)
    # every other endpoint; a profile sent with a query (a few hundred metres) needs ~20 kB
    max_json_body_bytes: int = Field(default=2**20, ge=1024)
    # comma-separated origins allowed by CORS; empty: no CORS headers at all
    cors_origins: str = ""
    # comma-separated addresses of TLS-terminating proxies whose X-Forwarded-For is believed
    trusted_proxies: str = ""
    # compute admission, per API process: the longest a request waits for its turn (then 503)
    query_deadline_s: float = Field(default=2.0, gt=0, le=600)
    verify_deadline_s: float = Field(default=30.0, gt=0, le=3600)
    # requests waiting for their turn, all keys together (then 503) and per key (then 429)
    query_queue: int = Field(default=64, ge=1, le=100_000)
    query_queue_per_key: int = Field(default=32, ge=1, le=100_000)
    verify_queue: int = Field(default=8, ge=1, le=10_000)
    # full simulations run in this many low-priority processes per API process
    verify_processes: int = Field(default=1, ge=1, le=64)
    # how much lower than the API's the pool processes' priority is (nice(2) increment): they
    # take only the CPU that queries leave
    pool_niceness: int = Field(default=10, ge=0, le=19)
    # a verify estimated to take longer than this (on 2 cores) is refused with 422
    verify_max_s: float = Field(default=20.0, gt=0, le=3600)
    # a request's head must arrive within this long (app.api.protocol); open connections per
    # API process; requests of one key in progress per API process (then 429); a body must
    # arrive within body_timeout_s (profile uploads: ten times as long), else 408
    head_timeout_s: float = Field(default=10.0, gt=0, le=600)
    max_connections: int = Field(default=2048, ge=16, le=1_000_000)
    # of those, from one client address (BFD_TRUSTED_PROXIES' are not counted: app.api.protocol)
    max_connections_per_address: int = Field(default=128, ge=1, le=1_000_000)
    max_in_flight_per_key: int = Field(default=32, ge=1, le=100_000)
    body_timeout_s: float = Field(default=30.0, gt=0, le=3600)

    @property
    def cache_name(self) -> str:
        """The default block-cache directory's name: one per database (app.store.cachedir)."""
        return hashlib.sha256(self.database_url.encode()).hexdigest()[:16]

    @property
    def cors_origin_list(self) -> list[str]:
        return [o.strip() for o in self.cors_origins.split(",") if o.strip()]

    @property
    def trusted_proxy_list(self) -> list[str]:
        return [a.strip() for a in self.trusted_proxies.split(",") if a.strip()]

    @field_validator("database_url")
    @classmethod
    def _known_database(cls, value: str) -> str:
        if not value.startswith(("sqlite:", "postgresql:", "postgresql+psycopg:")):
            raise ValueError("BFD_DATABASE_URL must be a sqlite:/// or postgresql:// URL")
        if value.startswith("postgresql://"):
            value = "postgresql+psycopg://" + value.removeprefix("postgresql://")
        return value

    @model_validator(mode="after")
    def _safe_in_production(self) -> Settings:
        if self.env == "production" and not self.admin_api_key:
            raise ValueError("BFD_ADMIN_API_KEY must be set when BFD_ENV=production")
        if self.admin_api_key is not None and len(self.admin_api_key) < 16:
            raise ValueError("BFD_ADMIN_API_KEY must be at least 16 characters")
        if self.admin_api_key is not None and is_burned(self.admin_api_key):
            raise ValueError("BFD_ADMIN_API_KEY is a published (burned) key; generate a new one")
        return self


@lru_cache
def get_settings() -> Settings:
    return Settings()
