"""Soak test with a real server on loopback: `.venv/bin/python benchmarks/soak.py`.

Needs `wrk` (Debian: `apt-get install wrk`) and benchmarks/.cache/default-set.bfdrs (written by
benchmarks/dae_engine.py).  Builds the same database as benchmarks/api_load.py (paper bridge, class-B
profile, default response set through store_block), starts `bfd serve --workers N`, warms every worker
process up, then holds a steady load for 10 minutes: wrk with 16 connections that together offer
about 300 requests/s of optimal-damping at random speeds over 60-120 km/h.  It measures:

* wrk's figures for the whole run: requests made, requests/s, p50/p99 latency, non-2xx responses and
  socket errors;
* the resident memory (VmRSS from /proc, so Linux only) of the uvicorn master and of every worker
  process, sampled every --sample-s seconds: after warm-up, at the end, the maximum and the
  least-squares slope over the second half of the run (MiB/min), a table with one row a minute, and
  a plot of RSS against time (--out, default benchmarks/soak-rss.png).

Exits with status 1 on any error: non-2xx responses, socket errors, errors in the server's log or a
worker process that went away during the run.  A shorter check: `--seconds 40 --sample-s 2`.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
from _common import need_default_set, need_wrk

# isort: split

import argparse
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from api_load import ADMIN, LUA, build_database, start_server, summary

MIB = 1024 * 1024


def rss_bytes(pid: int) -> int | None:
    """VmRSS of a process, or None if it has gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def children(pid: int) -> list[int]:
    """Direct children of a process (/proc/<pid>/task/*/children needs CONFIG_PROC_CHILDREN: scan)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue
        # the command name in parentheses may hold spaces: the parent pid is the second field after it
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            found.append(int(entry.name))
    return sorted(found)


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except (FileNotFoundError, ProcessLookupError):
        return ""


class Sampler:
    """RSS samples of the master and of its children (the uvicorn workers, found again every time)."""

    def __init__(self, master: int) -> None:
        self.master = master
        self.labels: dict[int, str] = {master: f"master (pid {master})"}
        self.times: list[float] = []  # s since the start of the soak
        self.rss: dict[int, dict[int, float]] = {}  # pid -> sample index -> MiB

    def sample(self, t: float) -> None:
        index = len(self.times)
        self.times.append(t)
        for pid in [self.master, *children(self.master)]:
            if pid not in self.labels:
                # uvicorn's workers run multiprocessing.spawn, which also starts a resource tracker
                command = cmdline(pid)
                kind = "worker" if "spawn_main" in command else "child"
                kind = "tracker" if "resource_tracker" in command else kind
                number = sum(1 for label in self.labels.values() if label.startswith(kind)) + 1
                self.labels[pid] = f"{kind} {number} (pid {pid})"
            value = rss_bytes(pid)
            if value is not None:
                self.rss.setdefault(pid, {})[index] = value / MIB

    def series(self, pid: int) -> tuple[np.ndarray, np.ndarray]:
        indices = sorted(self.rss.get(pid, {}))
        t = np.array([self.times[i] for i in indices])
        return t, np.array([self.rss[pid][i] for i in indices])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--database-url", help="default: a fresh SQLite file")
    parser.add_argument("--workers", type=int, default=2, help="uvicorn worker processes")
    parser.add_argument("--seconds", type=int, default=600, help="length of the soak")
    parser.add_argument("--connections", type=int, default=16)
    parser.add_argument(
        "--rate", type=int, default=300, help="requests/s offered by all connections together"
    )
    parser.add_argument("--sample-s", type=float, default=5.0, help="seconds between RSS samples")
    parser.add_argument(
        "--out", type=Path, default=Path(__file__).parent / "soak-rss.png", help="PNG of RSS over time"
    )
    args = parser.parse_args()
    need_wrk()
    need_default_set()
    if not Path("/proc/self/status").exists():
        sys.exit("RSS is read from /proc: Linux only")
    tmp = Path(tempfile.mkdtemp(prefix="bfd-soak-"))
    url = args.database_url or f"sqlite:///{tmp / 'bfd.sqlite3'}"
    t0 = time.perf_counter()
    bridge_id = build_database(url)
    print(f"database with the default set: {time.perf_counter() - t0:.1f} s ({url.split('@')[-1]})")
    log_path = tmp / "server.log"
    with log_path.open("wb") as log:
        server, base = start_server(url, args.workers, log)
    try:
        failures = soak(args, base, bridge_id, server, tmp, log_path)
    finally:
        server.terminate()
        server.wait(timeout=30)
        shutil.rmtree(tmp, ignore_errors=True)
    if failures:
        print("FAILED: " + "; ".join(failures))
        sys.exit(1)
    print("no errors")


def soak(
    args: argparse.Namespace,
    base: str,
    bridge_id: str,
    server: subprocess.Popen,
    tmp: Path,
    log_path: Path,
) -> list[str]:
    """Warm up, run wrk for --seconds while sampling RSS, report; the errors found, if any."""
    for _ in range(300):
        if server.poll() is not None:
            sys.exit(f"the server exited with {server.returncode}:\n{log_path.read_text()}")
        try:
            if httpx.get(f"{base}/healthz", timeout=1).status_code == 200:
                break
        except httpx.TransportError:
            time.sleep(0.1)
    else:
        sys.exit(f"the server did not answer /healthz:\n{log_path.read_text()}")
    key = httpx.post(f"{base}/v1/api-keys", headers={"X-API-Key": ADMIN}, json={"name": "soak"}).json()["key"]
    path = f"/v1/bridges/{bridge_id}/optimal-damping"
    paced, flat = tmp / "paced.lua", tmp / "flat.lua"
    # paced as in api_load.py: each connection pauses so that together they offer about --rate/s
    pause_ms = max(0, round(1000 * args.connections / args.rate) - 7)
    paced.write_text(LUA % {"key": key, "path": path, "seed": 1, "delay_ms": pause_ms})
    flat.write_text(LUA % {"key": key, "path": path, "seed": 2, "delay_ms": 0})
    first = time.perf_counter()
    r = httpx.post(
        f"{base}{path}",
        headers={"X-API-Key": key},
        json={"vehicle_id": "harris2007-5axle", "speed_kmh": 83.4},
        timeout=60,
    )
    assert r.status_code == 200, r.text
    # every worker process loads the set from the database once: warm them all up with the same load
    # over many connections (api_load.py's warm-up).  The kernel may give all the connections of one
    # round to the same worker, so go on until every worker holds the set: the set dominates a
    # worker's memory, so one without it has far less RSS than the others
    wrk_command = ["wrk", "-t2", f"-c{args.connections}", "--latency", "-s"]
    rounds, warm = 0, False
    while not warm and rounds < 10:
        subprocess.run([*wrk_command, str(flat), "-d5s", base], capture_output=True, check=True)
        rounds += 1
        worker_rss = [rss_bytes(pid) or 0 for pid in children(server.pid) if "spawn_main" in cmdline(pid)]
        warm = len(worker_rss) == args.workers and min(worker_rss) >= 0.8 * max(worker_rss)
    print(
        f"warm-up (every process loads the set once): {time.perf_counter() - first:.1f} s, {rounds} "
        f"round(s) of 5 s, worker RSS {', '.join(f'{r / MIB:.0f}' for r in worker_rss)} MiB"
        + ("" if warm else " (WARNING: not every worker seems to hold the set yet)")
    )
    sampler = Sampler(server.pid)
    workers_before = set(children(server.pid))
    log_before = log_path.stat().st_size
    print(
        f"soak: {args.connections} clients offering ~{args.rate}/s (pause {pause_ms} ms) for "
        f"{args.seconds} s, RSS every {args.sample_s:g} s"
    )
    start = time.monotonic()
    sampler.sample(0.0)
    load = subprocess.Popen(
        [*wrk_command, str(paced), f"-d{args.seconds}s", base], stdout=subprocess.PIPE, text=True
    )
    k, died = 1, None
    while True:
        # sleep until the next sample time unless wrk finishes first
        try:
            load.wait(timeout=max(0.0, start + k * args.sample_s - time.monotonic()))
            break
        except subprocess.TimeoutExpired:
            sampler.sample(time.monotonic() - start)
            k += 1
        if server.poll() is not None and died is None:
            # no server, nothing left to measure: stop wrk, which prints its figures on SIGINT
            died = time.monotonic() - start
            load.send_signal(signal.SIGINT)
    out = load.communicate()[0]
    sampler.sample(time.monotonic() - start)
    workers_after = set(children(server.pid))
    with log_path.open("rb") as log:
        log.seek(log_before)
        logged = log.read().decode(errors="replace")

    print(out)
    label = f"optimal-damping, {args.connections} clients offering ~{args.rate}/s for {args.seconds} s"
    summary(label, out)
    failures = []
    made = re.search(r"(\d+) requests in ([\d.]+\w+)", out)
    if load.returncode != 0 or made is None:
        failures.append(f"wrk exited with {load.returncode}, output not understood")
    else:
        print(f"requests made: {made.group(1)} in {made.group(2)}")
    non_2xx = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    if non_2xx:
        failures.append(f"{non_2xx.group(1)} non-2xx responses")
    socket_errors = re.search(r"Socket errors: (.+)", out)
    if socket_errors and sum(int(n) for n in re.findall(r"\d+", socket_errors.group(1))):
        failures.append(f"socket errors: {socket_errors.group(1)}")
    error_lines = [line for line in logged.splitlines() if line.startswith("ERROR") or "Traceback" in line]
    if error_lines:
        failures.append(f"{len(error_lines)} error lines in the server log, first: {error_lines[0]}")
    if died is not None:
        tail = "\n".join(logged.splitlines()[-5:])
        failures.append(
            f"the server exited with {server.returncode} at t = {died:.0f} s (wrk stopped), log ends:\n{tail}"
        )
    elif workers_after != workers_before:
        failures.append(f"worker processes changed: {sorted(workers_before)} -> {sorted(workers_after)}")

    report_rss(sampler)
    plot_rss(sampler, args, made.group(1) if made else "?")
    return failures


def report_rss(sampler: Sampler) -> None:
    pids = list(sampler.labels)
    print("\nRSS (MiB)              after warm-up      end      max  slope, 2nd half (MiB/min)")
    for pid in pids:
        t, rss = sampler.series(pid)
        if len(t) == 0:
            continue
        half = t >= t[-1] / 2
        slope = np.polyfit(t[half] / 60, rss[half], 1)[0] if half.sum() >= 2 else float("nan")
        gone = "" if t[-1] == sampler.times[-1] else f"  (last seen at t = {t[-1]:.0f} s)"
        name = sampler.labels[pid]
        print(f"{name:<24} {rss[0]:11.1f} {rss[-1]:8.1f} {rss.max():8.1f} {slope:+14.3f}{gone}")
    # one row a minute (the first sample at or after each whole minute) and the last sample
    times = np.array(sampler.times)
    rows = [int(np.argmax(times >= 60 * m)) for m in range(int(times[-1] // 60) + 1)]
    if rows[-1] != len(times) - 1:
        rows.append(len(times) - 1)
    print("\n  t (min) " + "".join(f"{sampler.labels[pid].split(' (')[0]:>11}" for pid in pids))
    for i in rows:
        cells = "".join(
            f"{sampler.rss[pid][i]:11.1f}" if i in sampler.rss.get(pid, {}) else f"{'-':>11}" for pid in pids
        )
        print(f"{times[i] / 60:9.2f}" + cells)


def plot_rss(sampler: Sampler, args: argparse.Namespace, made: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # above the RSS itself (from 0), below its change since the warm-up (where a leak would show)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, layout="constrained")
    styles = ["-", "--", "-.", ":"]
    for n, (pid, label) in enumerate(sampler.labels.items()):
        t, rss = sampler.series(pid)
        if len(t):
            style = {"linestyle": styles[n % len(styles)], "marker": ".", "markersize": 3, "label": label}
            top.plot(t / 60, rss, **style)
            bottom.plot(t / 60, rss - rss[0], **style)
    top.set_ylabel("RSS (MiB)")
    top.set_ylim(bottom=0)
    top.set_title(
        f"BFD soak: POST optimal-damping, {args.connections} clients offering ~{args.rate}/s, "
        f"{args.workers} workers ({made} requests)",
        fontsize=10,
    )
    top.legend(loc="center right")
    bottom.set_ylabel("RSS - RSS after warm-up (MiB)")
    bottom.set_xlabel("time since the end of the warm-up (min)")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    plt.close(fig)
    print(f"\nRSS plot: {args.out}")


if __name__ == "__main__":
    main()
