"""The test suite, a package so that its support code is importable as ``tests.support`` from the
tests and from the benchmark scripts alike (the project root is on ``sys.path``: pytest puts it
there for a package of tests, and the editable install of the project for every script)."""
