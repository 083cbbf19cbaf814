"""The test suite's wall time and where its CPU goes: `make test`'s steps (lint, then pytest in
TEST_PROCESSES processes) run N times in a work tree of each revision asked, one after another in
this run, so two revisions are compared on the same machine at the same time.

    .venv/bin/python benchmarks/suite.py [--rev HEAD] [--rev OLD] [--runs 1] [--processes 4]

Each revision gets a `git worktree` under $TMPDIR with this checkout's .venv and .tools linked
(never `make` there: its `uv sync` would point the shared venv at the work tree) and
PYTHONPATH set to it. A revision's first run compiles numba's cache of its own, as a fresh clone
does. Printed per run: wall seconds, the lint's seconds, pytest's summary line, the CPU of the
test processes and of the processes they waited for (their servers, CLIs, browsers; processes
killed rather than waited for are not counted, nor is PostgreSQL's), and the ten test files of
most CPU. `--processes 0` runs pytest in one process, as `make test` did before pytest-xdist.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLUGIN = """
import json, os, resource, time
import pytest
_rows = []
def _cpu():
    s = resource.getrusage(resource.RUSAGE_SELF); c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime
@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    s0, c0 = _cpu(); t0 = time.perf_counter()
    yield
    s1, c1 = _cpu()
    _rows.append((item.nodeid, s1 - s0, c1 - c0, time.perf_counter() - t0))
def pytest_sessionfinish(session):
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    with open(os.path.join(os.environ["BFD_SUITE_CPU_DIR"], f"cpu-{worker}.json"), "w") as f:
        json.dump(_rows, f)
"""
LINT = [
    ["ruff", "check", "app", "workers", "tests", "benchmarks", "migrations", "examples"],
    ["ruff", "format", "--check", "app", "workers", "tests", "benchmarks", "migrations", "examples"],
    ["mypy"],
    ["lint-imports", "--no-cache"],
]


def worktree(rev: str, base: Path) -> Path:
    sha = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, capture_output=True, text=True, check=True)
    tree = base / sha.stdout.strip()[:10]
    if not tree.exists():
        subprocess.run(["git", "worktree", "add", "-f", "--detach", str(tree), rev], cwd=ROOT, check=True)
        for link in (".venv", ".tools"):
            if (ROOT / link).exists():
                (tree / link).symlink_to(ROOT / link)
    return tree


def run_once(tree: Path, processes: int) -> None:
    binary = ROOT / ".venv" / "bin"
    cpu_dir = Path(tempfile.mkdtemp(prefix="bfd-suite-cpu-"))
    (cpu_dir / "bfd_suite_cpu.py").write_text(PLUGIN)
    env = {
        **os.environ,
        "PYTHONPATH": f"{tree}:{cpu_dir}",
        "BFD_SUITE_CPU_DIR": str(cpu_dir),
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    start = time.perf_counter()
    lint_ok = all(
        subprocess.run([str(binary / c[0]), *c[1:]], cwd=tree, env=env, capture_output=True).returncode == 0
        for c in LINT
        if c[0] != "lint-imports" or "importlinter" in (tree / "pyproject.toml").read_text()
    )
    lint_s = time.perf_counter() - start
    parallel = ["-n", str(processes), "--dist", "worksteal"] if processes else []
    out = subprocess.run(
        [str(binary / "pytest"), "-q", "-p", "no:cacheprovider", "-p", "bfd_suite_cpu", *parallel],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
    )
    wall_s = time.perf_counter() - start
    summary = [line for line in out.stdout.splitlines() if " passed" in line or " failed" in line]
    rows = [row for f in cpu_dir.glob("cpu-*.json") for row in json.loads(f.read_text())]
    own, waited = sum(r[1] for r in rows), sum(r[2] for r in rows)
    print(f"  wall {wall_s:.0f} s (lint {lint_s:.0f} s, {'ok' if lint_ok else 'FAILED'}); {summary[-1:]}")
    print(f"  CPU: test processes {own:.0f} s, processes they waited for {waited:.0f} s")
    by_file: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for node, s, c, _ in rows:
        entry = by_file[node.split("::")[0]]
        entry[0] += s
        entry[1] += c
        entry[2] += 1
    for name, (s, c, n) in sorted(by_file.items(), key=lambda kv: -(kv[1][0] + kv[1][1]))[:10]:
        print(f"    {name:40s} {int(n):4d} tests  {s:6.0f} + {c:6.0f} s CPU")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rev", action="append", help="revision (repeat to compare); default HEAD")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--processes", type=int, default=4, help="pytest-xdist processes; 0: one process")
    args = parser.parse_args()
    base = Path(tempfile.gettempdir()) / "bfd-suite-trees"
    base.mkdir(exist_ok=True)
    trees = {rev: worktree(rev, base) for rev in args.rev or ["HEAD"]}
    print(f"{os.cpu_count()} CPUs; load average {os.getloadavg()}")
    for i in range(args.runs):
        for rev, tree in trees.items():
            print(f"{rev} ({tree.name}) run {i + 1}:")
            sys.stdout.flush()
            run_once(tree, args.processes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
