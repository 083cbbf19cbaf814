"""What the tests and the benchmark scripts share, free of fixtures (those are in tests/conftest.py,
built on these modules):

- ``servers``: ``bfd serve`` as a subprocess (``LiveServer``), a free port, waiting for state;
- ``databases``: fresh PostgreSQL databases, a migrated database, a snapshot of every row;
- ``seeding``: the small response set of the live tests, and an in-process Dask to run jobs on;
- ``floods``: a client that sends large bodies without a key in a loop;
- ``environment``: the service's settings (``BFD_*``) removed from the environment, the tests' own kept.

None of them sets the BLAS threads or imports numpy or the app at import (they import what they
use when called): the caller (tests/conftest.py, benchmarks/_common.py) sets the environment first.
"""
