"""The environment of a test run, or of a benchmark that starts the service's processes."""

import os


def drop_service_settings() -> None:
    """Remove every ``BFD_`` variable from ``os.environ`` but the tests' own knobs (``BFD_TEST_*``).

    The service's settings come from the caller alone, never from the shell that runs it: a
    BFD_DASK_SCHEDULER there would send work to a remote scheduler, a BFD_DATABASE_URL to a real
    database, and every Settings() and every subprocess (they copy os.environ) would see it.
    """
    for variable in [v for v in os.environ if v.startswith("BFD_") and not v.startswith("BFD_TEST_")]:
        del os.environ[variable]
