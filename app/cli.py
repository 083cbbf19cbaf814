"""The ``bfd`` command line (names fixed by the interface contract)."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

from pydantic import ValidationError

from app.blas import one_blas_thread
from app.errors import InputError, Invalid
from app.formats.json_input import read_json

# what a shell reports for a process that SIGPIPE ended (128 + 13), as `yes | head -1` leaves it:
# distinct from 1 (a line of a study failed) and 2 (bad input)
CLOSED_STDOUT_STATUS = 141


def _read_json(path: str) -> Any:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not valid UTF-8 at byte {exc.start + 1}") from None
    try:  # the API's reader: JSON nested too deep is one error, not a RecursionError
        return read_json(text, field=path)
    except Invalid as exc:
        raise InputError(str(exc)) from None


def simulate(path: str) -> dict[str, Any]:
    """``bfd simulate FILE.json``: the full time-domain simulation, one JSON object."""
    return simulate_case(_read_json(path))


def simulate_case(data: Any) -> dict[str, Any]:
    """One crossing from the decoded input object (the single file's or one line's)."""
    import numpy as np

    from app.formats.inputs import SimulateIn, SpanIn, first_error, vehicle_from_json
    from app.physics.beam import BridgeError
    from app.physics.crossing import Crossing, CrossingError, ProfileRoad, simulate_crossing
    from app.physics.effects import load_effects
    from app.physics.profile import ProfileError
    from app.physics.vehicle import VehicleError

    try:
        request = SimulateIn.model_validate(data)
    except ValidationError as exc:
        raise InputError(first_error(exc)) from None
    try:
        vehicle = vehicle_from_json(request.vehicle)
        bridge = request.bridge.to_deck()
        effects = load_effects(bridge, request.bridge.effect_list())
        if request.damping_kns_m is None:
            dampings_ns_m = np.array([vehicle.passive_damping_ns_m])
        else:
            dampings_ns_m = np.asarray(request.damping_kns_m) * 1e3
        if request.profile is None:
            crossing_kw: dict[str, Any] = {"start_x_m": 0.0}
            road = None
        else:
            knots = request.profile.to_knots(request.tyre_filter_m)
            crossing_kw = {"start_x_m": knots.x0_m}
            road = ProfileRoad.from_arrays(knots.x0_m, knots.dx_m, knots.elevation_m)
        if request.dt_max_s is not None:
            crossing_kw["dt_max_s"] = request.dt_max_s
        crossing = Crossing(request.speed_kmh, **crossing_kw)
        result = simulate_crossing(vehicle, bridge, crossing, road, dampings_ns_m, effects=effects)
    except (VehicleError, BridgeError, CrossingError, ProfileError) as exc:
        raise InputError(str(exc)) from None
    rms_force = result.rms_dynamic_contact_force_n[:, :, 0]
    rms_ride = result.rms_ride_acceleration_m_s2[:, 0]
    first_moment = effects.first_moment()
    single_span = isinstance(request.bridge, SpanIn) or len(request.bridge.spans_m) == 1
    effect_daf, governing = result.effect_daf[:, :, 0], result.governing_effect[:, 0]

    def one(i: int, c: float) -> dict[str, Any]:
        answer: dict[str, Any] = {
            "damping_kns_m": float(c / 1e3),
            "daf": float(effect_daf[governing[i], i]),
            "governing_effect": int(governing[i]),
            "effects": [
                {
                    "kind": e.kind,
                    "x_m": e.x_m,
                    "static_max": float(result.static_extreme[k]),
                    "dynamic_max": float(result.dynamic_extreme[k, i, 0]),
                    "daf": float(effect_daf[k, i]),
                }
                for k, e in enumerate(result.effects)
            ],
        }
        if single_span:
            answer["max_midspan_deflection_m"] = float(result.max_deflection_m[i, 0])
        answer["rms_dynamic_contact_force_n"] = dict(
            zip(vehicle.contact_names, map(float, rms_force[i]), strict=True)
        )
        answer["rms_ride_acceleration_m_s2"] = float(rms_ride[i])
        return answer

    return {
        # the first moment effect's static extreme: a simply supported span's M0 of eq. (13)
        "m0_nm": None if first_moment is None else float(result.static_extreme[first_moment]),
        "speed_kmh": request.speed_kmh,
        "vehicle": vehicle.name,
        "time_step_s": result.grid.dt_s,
        "frequencies_hz": [float(w / (2 * np.pi)) for w in bridge.omega_rad_s],
        "results": [one(i, c) for i, c in enumerate(result.damping_ns_m)],
    }


def is_batch(path: str) -> bool:
    """JSON Lines, one case a line: a ``.jsonl`` file or ``-`` (stdin)."""
    return path == "-" or path.endswith(".jsonl")


def _parse_line(raw: bytes) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise InputError(f"not valid UTF-8 at byte {exc.start + 1}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} at column {exc.colno}") from None
    except RecursionError:  # a line is one of many: it must not end the run as a traceback
        raise InputError("not valid JSON: nested too deep") from None


def simulate_lines(lines: Iterable[bytes], out: IO[str], err: IO[str]) -> int:
    """``bfd simulate FILE.jsonl`` (or ``-``): each non-blank line is one case, its result (or
    ``{"line": N, "error": ...}``) one line of ``out``, written and flushed as it is done, so a
    study of any length holds one case at a time.  Returns the number of lines that failed.

    The bridge and vehicle are built afresh for every line, not cached: building both costs
    ~0.2 ms against ~40-60 ms for the crossing (benchmarks/README.md)."""
    failed = 0
    for number, raw in enumerate(lines, start=1):
        if not raw.strip():
            continue  # still counted: the numbers are the file's own line numbers
        try:
            result = simulate_case(_parse_line(raw))
        except InputError as exc:
            failed += 1
            result = {"line": number, "error": str(exc)}
            print(f"bfd simulate: line {number}: {exc}", file=err, flush=True)
        json.dump(result, out)
        out.write("\n")
        out.flush()
    return failed


def simulate_batch(path: str) -> int:
    """Run every line of ``path`` (``-``: stdin); 1 if any line failed, else 0."""
    if path == "-":
        return 1 if simulate_lines(sys.stdin.buffer, sys.stdout, sys.stderr) else 0
    try:
        source = open(path, "rb")  # bytes: a bad byte is its own line's error
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror}") from None
    with source:
        return 1 if simulate_lines(source, sys.stdout, sys.stderr) else 0


def simulate_command(path: str) -> int:
    """``bfd simulate PATH``, either form.  A stdout closed by its reader (``| head -1``) ends the
    run at the next write, quietly, with `CLOSED_STDOUT_STATUS`; the cases after it are not run."""
    try:
        if is_batch(path):
            return simulate_batch(path)
        json.dump(simulate(path), sys.stdout)
        sys.stdout.write("\n")
        sys.stdout.flush()  # a closed stdout is met here, not in the interpreter's last flush
        return 0
    except BrokenPipeError:
        _stdout_to_devnull()
        return CLOSED_STDOUT_STATUS


def _stdout_to_devnull() -> None:
    """Python flushes stdout once more at exit, and what its buffer still holds would fail again
    (``Exception ignored ... BrokenPipeError``): its descriptor goes to /dev/null instead."""
    try:
        fd = sys.stdout.fileno()
    except (OSError, ValueError):  # no descriptor (a test's capture): no flush at exit to fail
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
    finally:
        os.close(devnull)


def serve(workers: int) -> None:
    """``bfd serve``: migrate, seed the presets, then run the API."""
    from app.server import checked_settings, db_upgrade, run_api

    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    s = checked_settings()
    db_upgrade()
    run_api(s, workers)


def reproduce(out: str, set_path: str | None, seeds: int) -> None:
    """``bfd reproduce``: write the validation report (progress on stderr)."""
    from app.physics.response_codec import ResponseFormatError
    from app.physics.responses import ResponseError
    from app.service.reproduce import ReportSize, run

    if seeds < 1:
        raise InputError(f"--seeds must be >= 1, got {seeds}")
    if set_path is not None and not Path(set_path).is_file():
        raise InputError(f"--set {set_path}: no such file")
    try:
        report = run(Path(out), Path(set_path) if set_path else None, ReportSize(seeds=seeds))
    except (ResponseFormatError, ResponseError) as exc:
        raise InputError(f"--set {set_path}: {exc}") from None
    print(report)


def main(argv: Sequence[str] | None = None) -> int:
    one_blas_thread()  # before numpy is imported
    parser = argparse.ArgumentParser(prog="bfd", description="Bridge-Friendly Damping")
    commands = parser.add_subparsers(dest="command", required=True)
    sim = commands.add_parser(
        "simulate", help="full time-domain simulation of one crossing (or one per line of a .jsonl)"
    )
    sim.add_argument(
        "file",
        help="JSON input: bridge, vehicle, speed_kmh, damping_kns_m, profile; "
        "a .jsonl file or - (stdin): one such object a line, one result a line",
    )
    rep = commands.add_parser("reproduce", help="the paper's validation: a report folder with plots")
    rep.add_argument("--out", default="bfd-report", help="folder for report.md and the plots")
    rep.add_argument(
        "--set", default=None, help="a response-set file from an earlier run (skips computing it)"
    )
    rep.add_argument("--seeds", type=int, default=3, help="seeds per artificial roughness (default 3)")
    db = commands.add_parser("db", help="database administration")
    db_commands = db.add_subparsers(dest="db_command", required=True)
    db_commands.add_parser("upgrade", help="bring the database at BFD_DATABASE_URL to the newest schema")
    commands.add_parser(
        "worker", help="run queued precompute jobs (Dask: BFD_DASK_SCHEDULER or a LocalCluster)"
    )
    commands.add_parser("seed", help="add the paper's bridge (class-B profile) and queue its precompute")
    commands.add_parser("up", help="migrate, seed, start a worker and the API (the README's make run)")
    serve_cmd = commands.add_parser(
        "serve", help="the HTTP API on BFD_HOST:BFD_PORT (default 127.0.0.1:8000)"
    )
    serve_cmd.add_argument("--workers", type=int, default=1, help="uvicorn worker processes (default 1)")
    args = parser.parse_args(argv)
    # the service's settings only where a command runs the service: pydantic-settings is ~0.25 s
    # of every `bfd simulate`'s start-up otherwise

    try:
        if args.command == "db":
            from app.server import db_upgrade

            db_upgrade()
        elif args.command == "seed":
            from app.local import seed
            from app.server import checked_settings, db_upgrade

            db_upgrade()
            bridge_id, job_id = seed(checked_settings())
            print(f"bridge {bridge_id}, precompute job {job_id}")
        elif args.command == "up":
            from app.local import KeyFileError, up
            from app.server import checked_settings

            checked_settings()  # production without BFD_ADMIN_API_KEY stops here, before a key is made up
            try:
                up()
            except KeyFileError as exc:
                raise InputError(str(exc)) from None
        elif args.command == "serve":
            serve(args.workers)
        elif args.command == "worker":
            from app.server import checked_settings
            from workers.runner import main as worker_main

            worker_main(checked_settings())
        elif args.command == "simulate":
            return simulate_command(args.file)
        elif args.command == "reproduce":
            reproduce(args.out, args.set, args.seeds)
    except InputError as exc:
        print(f"bfd {args.command}: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
