"""Faults, each injected for real, with figures: `.venv/bin/python benchmarks/faults.py`.

Options: `--seconds N` (length of the API fault's load, default 60), `--only {worker,api,postgres}`, and
`--postgres` to add the database fault.  That one STOPS the machine's PostgreSQL server for about 5 s
(`pg_ctlcluster --skip-systemctl-redirect VERSION main stop -m fast`, then `start`, always restarted in
a `finally`): never run it while anything else uses that server.  Needs
benchmarks/.cache/default-set.bfdrs (written by benchmarks/dae_engine.py).  CI-sized versions of the
same faults: tests/test_faults.py.

One module per fault (its docstring says what is injected and measured), run here in this order:

1. worker (fault_worker.py): `kill -9` of the precompute worker's process group mid-job, 3 times;
2. api (fault_api.py): SIGKILL of the `bfd serve --workers 2` master every 15 s under load, and a
   restart each time;
3. postgres (fault_postgres.py, `--postgres`): the PostgreSQL server stopped for about 5 s under load.

Ends with one markdown table (fault, injected, survived, requests tried, errors and where, data lost)
and exits 1 if a figure that must be 0 is not.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _faults_common import STARTED, Outcome, group_members, kill_group

# isort: split

import argparse
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import fault_api
import fault_postgres
import fault_worker
from _common import need_default_set

from tests.support.environment import drop_service_settings


def table(rows: list[Outcome]) -> str:
    lines = [
        "| fault | injected | survived | requests tried | errors (and where) | data lost |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r.fault} | {r.injected} | {r.survived} | {r.requests} | {r.errors} | {r.data_lost} |"
        for r in rows
    ]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the API fault's load")
    parser.add_argument("--postgres", action="store_true", help="also stop the PostgreSQL server for ~5 s")
    parser.add_argument("--only", choices=("worker", "api", "postgres"))
    args = parser.parse_args()
    if args.only == "postgres" and not args.postgres:
        parser.error("--only postgres needs --postgres too: it stops the machine's PostgreSQL server")
    need_default_set()
    # the service's settings come from here alone, as in the tests: a BFD_DATABASE_URL or
    # BFD_DASK_SCHEDULER in the shell must not reach the servers and workers this starts
    drop_service_settings()
    # a SIGTERM ends the run through the finally blocks: PostgreSQL restarted, own processes killed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    tmp = Path(tempfile.mkdtemp(prefix="bfd-faults-"))
    print(f"logs and databases in {tmp}", flush=True)
    rows: list[Outcome] = []
    steps: list[tuple[str, Callable[[], Outcome]]] = [
        ("worker", lambda: fault_worker.run(tmp)),
        ("api", lambda: fault_api.run(tmp, args.seconds)),
    ]
    if args.postgres:
        steps.append(("postgres", lambda: fault_postgres.run(tmp)))
    try:
        for name, step in steps:
            if args.only in (None, name):
                try:
                    rows.append(step())
                except Exception as exc:  # a fault that could not be run at all is a failure too
                    row = Outcome(name, errors=f"not run to the end: {type(exc).__name__}: {exc}")
                    row.violations.append(row.errors)
                    print(f"  {row.errors}", flush=True)
                    rows.append(row)
        if not args.postgres and args.only is None:
            rows.append(Outcome("PostgreSQL server stopped", injected="not run (needs --postgres)"))
    finally:
        for pgid in list(STARTED):  # kill_group forgets the groups it empties
            if group_members(pgid):
                kill_group(pgid)
    print("\n## Summary\n\n" + table(rows), flush=True)
    violations = [f"{r.fault}: {v}" for r in rows for v in r.violations]
    if violations:
        print("\nFAILED:\n" + "\n".join(f"- {v}" for v in violations))
        return 1
    for db in tmp.glob("*.sqlite3*"):  # the logs stay for reading
        db.unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main())
