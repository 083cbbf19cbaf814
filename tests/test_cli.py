"""`bfd simulate` as a user runs it: the installed console script, from another directory."""

import functools
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from app.formats.json_input import MAX_JSON_DEPTH
from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle

BFD = shutil.which("bfd") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "bfd")
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper-crossing.json"


def run(tmp_path, payload):
    path = tmp_path / "in.json"
    path.write_text(payload if isinstance(payload, str) else json.dumps(payload))
    return subprocess.run(
        [BFD, "simulate", str(path)], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )


def base_input():
    return {
        "bridge": {
            "name": "b",
            "span_m": 10.0,
            "first_frequency_hz": 10.0,
            "mass_per_length_kg_m": 17125.0,
            "damping_ratio": 0.015,
            "n_modes": 6,
        },
        "vehicle": "harris2007-5axle",
        "speed_kmh": 72.0,
        "damping_kns_m": [10.0],
    }


def test_example_runs_and_follows_the_contract(tmp_path):
    done = subprocess.run(
        [BFD, "simulate", str(EXAMPLE)], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    example = json.loads(EXAMPLE.read_text())
    dampings = example["damping_kns_m"]
    assert [r["damping_kns_m"] for r in out["results"]] == dampings
    for r in out["results"]:
        assert math.isfinite(r["daf"])
        assert 1e-4 < r["max_midspan_deflection_m"] < 1e-2  # positive down, sub-millimetre here

    # the same crossing simulated in this process, built from the file by hand: the bridge's
    # numbers, the preset, and the profile as it is (already on 0.1 m knots, no tyre filter), the
    # truck starting at its first point
    b, p = example["bridge"], example["profile"]
    assert (p["dx_m"], "tyre_filter_m" in example, example["vehicle"]) == (0.1, False, "harris2007-5axle")
    truck = build_vehicle("harris2007-5axle")
    here = simulate_crossing(
        truck,
        Bridge(
            span_m=b["span_m"],
            first_frequency_hz=b["first_frequency_hz"],
            mass_per_length_kg_m=b["mass_per_length_kg_m"],
            damping_ratio=b["damping_ratio"],
            n_modes=b["n_modes"],
        ),
        Crossing(example["speed_kmh"], start_x_m=p["x0_m"]),
        ProfileRoad.from_arrays(p["x0_m"], p["dx_m"], np.asarray(p["elevation_m"])),
        np.asarray(dampings) * 1e3,
    )
    # JSON carries each float's shortest repr, which reads back exactly: equal to rounding
    close = functools.partial(pytest.approx, rel=1e-12, abs=0)
    assert out["m0_nm"] == close(here.m0_nm) and out["time_step_s"] == close(here.grid.dt_s)
    assert (out["speed_kmh"], out["vehicle"]) == (example["speed_kmh"], truck.name)
    for i, r in enumerate(out["results"]):
        assert r["daf"] == close(here.daf[i, 0])
        assert r["max_midspan_deflection_m"] == close(here.max_deflection_m[i, 0])
        assert r["rms_ride_acceleration_m_s2"] == close(here.rms_ride_acceleration_m_s2[i, 0])
        forces = here.rms_dynamic_contact_force_n[i, :, 0]
        assert r["rms_dynamic_contact_force_n"] == {
            name: close(float(f)) for name, f in zip(truck.contact_names, forces, strict=True)
        }


def test_moving_force_at_a_crawl_has_daf_one(tmp_path):
    payload = base_input() | {
        "vehicle": {
            "preset": "sprung-mass",
            "parameters": {"mass_kg": 10000, "stiffness_n_m": 0, "damping_ns_m": 0},
        },
        "speed_kmh": 0.5,
    }
    payload.pop("damping_kns_m")  # the sprung mass's parameters fix its damping
    done = run(tmp_path, payload)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    # M0 of a single load P at midspan is P L / 4
    assert out["m0_nm"] == pytest.approx(10000 * 9.81 * 10 / 4, rel=1e-12)
    assert out["results"][0]["daf"] == pytest.approx(1.0, abs=1e-3)
    assert out["results"][0]["damping_kns_m"] == 0.0


def test_damping_is_read_in_kns_per_m(tmp_path):
    explicit = json.loads(run(tmp_path, base_input()).stdout)
    default = base_input()
    default.pop("damping_kns_m")  # the truck's passive drive-axle damping: 10 kNs/m
    implicit = json.loads(run(tmp_path, default).stdout)
    assert implicit["results"][0]["damping_kns_m"] == 10.0
    assert implicit["results"][0]["daf"] == explicit["results"][0]["daf"]


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda p: p.pop("speed_kmh"), "speed_kmh: Field required"),
        (lambda p: p["bridge"].pop("span_m"), "bridge.span_m: Field required"),
        (lambda p: p.update(speed_kmh=-10), "speed_kmh: Input should be greater than 0"),
        (lambda p: p.update(speed_kmh=0), "speed_kmh: Input should be greater than 0"),
        (lambda p: p.update(profile={"x0_m": -5, "dx_m": 0.1, "elevation_m": []}), "profile.elevation_m"),
        (lambda p: p.update(profile={"x0_m": -5, "dx_m": 0.1, "elevation_m": [0.0]}), "profile.elevation_m"),
        (lambda p: p.update(profile={"x0_m": -5, "dx_m": -0.1, "elevation_m": [0.0, 0.1]}), "profile.dx_m"),
        (
            lambda p: p.update(profile={"x0_m": -5, "dx_m": 0.1, "elevation_m": [0.0, 0.1]}),
            "must cover the deck",
        ),
        (
            lambda p: p.update(profile={"x0_m": 2, "dx_m": 0.1, "elevation_m": [0.0] * 200}),
            "profile.x0_m must be <= 0",
        ),
        (lambda p: p.update(vehicle="no-such-truck"), "unknown preset"),
        (
            lambda p: p.update(vehicle={"preset": "sprung-mass", "parameters": {"mass": 1}}),
            "vehicle.parameters.mass",
        ),
        (lambda p: p.update(damping_kns_m=[-5.0]), "damping_kns_m.0"),
        (lambda p: p.update(surprise=1), "surprise: Extra inputs are not permitted"),
    ],
)
def test_bad_input_names_the_field(tmp_path, mutate, fragment):
    payload = base_input()
    mutate(payload)
    done = run(tmp_path, payload)
    assert done.returncode != 0
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0], done.stderr


@pytest.mark.parametrize("literal", ["NaN", "Infinity"])
def test_non_finite_elevation_is_refused(tmp_path, literal):
    payload = base_input()
    payload["profile"] = {"x0_m": -1.0, "dx_m": 0.1, "elevation_m": [0.0] * 120}
    text = json.dumps(payload).replace("[0.0, 0.0, 0.0,", f"[0.0, {literal}, 0.0,", 1)
    done = run(tmp_path, text)
    assert done.returncode != 0
    assert "profile.elevation_m: sample 1 must be a finite number" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1


def test_unreadable_and_invalid_json(tmp_path):
    done = subprocess.run(
        [BFD, "simulate", str(tmp_path / "missing.json")], capture_output=True, text=True, timeout=120
    )
    assert done.returncode != 0 and "cannot read" in done.stderr
    done = run(tmp_path, "{not json")
    assert done.returncode != 0 and "not valid JSON" in done.stderr


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"[" * 100_000, f"JSON nested more than {MAX_JSON_DEPTH} levels deep"),  # unterminated
        (b"[" * 100_000 + b"]" * 100_000, f"JSON nested more than {MAX_JSON_DEPTH} levels deep"),
        (b'{"a": ' * 100_000 + b"1" + b"}" * 100_000, f"JSON nested more than {MAX_JSON_DEPTH} levels deep"),
        (b'{"speed_kmh": "\xff"}', "not valid UTF-8 at byte 16"),
    ],
)
def test_json_nested_too_deep_or_not_utf8_is_one_error_line(tmp_path, capsys, content, problem):
    from app.cli import main

    path = tmp_path / "in.json"
    path.write_bytes(content)
    status = main(["simulate", str(path)])
    done = capsys.readouterr()
    assert (status, done.out) == (2, "")
    assert done.err == f"bfd simulate: error: {path}: {problem}" + (
        " (arrays and objects within each other)\n" if "nested" in problem else "\n"
    )


def test_a_closed_stdout_ends_a_study_quietly(tmp_path):
    """`bfd simulate cases.jsonl | head -1`: the reader takes the first result and closes the pipe;
    the next result's write meets the closed pipe.  Fed on stdin so that the second case arrives
    only after the pipe is closed."""
    case = (json.dumps(small_case(90.0, [10.0])) + "\n").encode()
    proc = subprocess.Popen(
        [BFD, "simulate", "-"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    proc.stdin.write(case)
    proc.stdin.flush()
    first = proc.stdout.readline()
    proc.stdout.close()
    proc.stdin.write(case * 3)
    proc.stdin.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141
    assert err == b""  # no traceback, no "Exception ignored" at the interpreter's exit
    assert json.loads(first)["speed_kmh"] == 90.0


def test_a_closed_stdout_ends_the_single_form_quietly(tmp_path):
    """`bfd simulate case.json | head -c 0`: the one result is written to a closed pipe.  The input
    is /dev/stdin, sent after the pipe is closed, so the write comes after the close."""
    proc = subprocess.Popen(
        [BFD, "simulate", "/dev/stdin"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    assert proc.stdin is not None and proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    proc.stdin.write(json.dumps(small_case(90.0, [10.0])).encode())
    proc.stdin.close()
    err = proc.stderr.read()
    assert (proc.wait(timeout=120), err) == (141, b"")


# ---- JSON Lines: one case a line, in this process ----


def small_case(speed_kmh, dampings_kns_m, profile=False):
    case = base_input() | {"speed_kmh": speed_kmh, "damping_kns_m": dampings_kns_m}
    case["bridge"] = case["bridge"] | {"n_modes": 3}
    if profile:  # 1 m of approach, past the deck's end
        elevation = [0.002 * math.sin(0.7 * k) for k in range(120)]
        case["profile"] = {"x0_m": -1.0, "dx_m": 0.1, "elevation_m": elevation}
    return case


def single(tmp_path, capsys, case):
    """What `bfd simulate case.json` answers for one case: (exit status, stdout object or None,
    stderr)."""
    from app.cli import main

    path = tmp_path / "single.json"
    path.write_text(json.dumps(case))
    status = main(["simulate", str(path)])
    done = capsys.readouterr()
    return status, json.loads(done.out) if done.out else None, done.err


def batch(capsys, argv):
    from app.cli import main

    status = main(argv)
    done = capsys.readouterr()
    return status, [json.loads(line) for line in done.out.splitlines()], done.err.splitlines()


def write_lines(tmp_path, lines):
    path = tmp_path / "cases.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_batch_gives_each_line_the_single_forms_result_in_order(tmp_path, capsys):
    cases = [small_case(90.0, [10.0]), small_case(120.0, [5.0, 30.0], profile=True), small_case(72.0, [45.0])]
    path = write_lines(tmp_path, [json.dumps(c) for c in cases])
    status, out, err = batch(capsys, ["simulate", str(path)])
    assert (status, err) == (0, [])
    assert [r["speed_kmh"] for r in out] == [90.0, 120.0, 72.0]
    for case, result in zip(cases, out, strict=True):
        assert single(tmp_path, capsys, case) == (0, result, "")


def test_bad_lines_are_reported_in_place_and_the_others_run(tmp_path, capsys):
    good = small_case(100.0, [10.0])
    bad_speed = good | {"speed_kmh": -10}
    bad_truck = good | {"vehicle": {"preset": "sprung-mass", "parameters": {"mass_kg": -5}}}
    lines = [json.dumps(good), "{not json", json.dumps(bad_speed), json.dumps(good), json.dumps(bad_truck)]
    status, out, err = batch(capsys, ["simulate", str(write_lines(tmp_path, lines))])
    assert status == 1
    assert len(out) == 5
    _, expected, _ = single(tmp_path, capsys, good)
    assert out[0] == out[3] == expected
    assert out[1]["line"] == 2 and out[1]["error"].startswith("not valid JSON")
    # the field named as the single form names it: its one stderr line, less its prefix
    for i, case in ((2, bad_speed), (4, bad_truck)):
        single_status, nothing, single_err = single(tmp_path, capsys, case)
        assert (single_status, nothing) == (2, None)
        assert out[i] == {"line": i + 1, "error": single_err.strip().removeprefix("bfd simulate: error: ")}
    assert out[2]["error"] == "speed_kmh: Input should be greater than 0 (got -10)"
    assert "mass_kg" in out[4]["error"]
    assert err == [
        f"bfd simulate: line 2: {out[1]['error']}",
        f"bfd simulate: line 3: {out[2]['error']}",
        f"bfd simulate: line 5: {out[4]['error']}",
    ]


def test_blank_lines_are_skipped_but_counted(tmp_path, capsys):
    good = json.dumps(small_case(110.0, [10.0]))
    lines = ["", good, "   \r", json.dumps(small_case(110.0, [-1.0])), "", good]
    status, out, err = batch(capsys, ["simulate", str(write_lines(tmp_path, lines))])
    assert status == 1
    assert len(out) == 3 and out[0] == out[2] and "results" in out[0]
    assert out[1]["line"] == 4 and out[1]["error"].startswith("damping_kns_m.0")
    assert len(err) == 1 and err[0].startswith("bfd simulate: line 4: damping_kns_m.0")


def test_dash_reads_json_lines_from_stdin(tmp_path, capsys, monkeypatch):
    import io

    cases = [small_case(95.0, [10.0]), small_case(105.0, [20.0])]
    data = "\n".join(json.dumps(c) for c in cases).encode()  # no newline after the last line
    monkeypatch.setattr("sys.stdin", io.TextIOWrapper(io.BytesIO(data), encoding="utf-8"))
    status, out, err = batch(capsys, ["simulate", "-"])
    assert (status, err) == (0, [])
    assert out == [single(tmp_path, capsys, c)[1] for c in cases]


def test_each_result_is_written_before_the_next_line_is_read(tmp_path):
    import io

    from app.cli import simulate_lines

    out, err = io.StringIO(), io.StringIO()
    seen = []

    def lines():
        for speed in (90.0, 100.0, 110.0):
            seen.append(out.getvalue().count("\n"))  # results written before this line is read
            yield json.dumps(small_case(speed, [10.0])).encode() + b"\n"
        seen.append(out.getvalue().count("\n"))

    assert simulate_lines(lines(), out, err) == 0
    assert seen == [0, 1, 2, 3]


def test_unreadable_jsonl_is_one_error(tmp_path, capsys):
    status, out, err = batch(capsys, ["simulate", str(tmp_path / "missing.jsonl")])
    assert (status, out) == (2, [])
    assert len(err) == 1 and "missing.jsonl: cannot read" in err[0]


def test_console_script_streams_stdin(tmp_path):
    lines = [json.dumps(small_case(120.0, [10.0])), "[1, 2", json.dumps(small_case(90.0, [10.0]))]
    done = subprocess.run(
        [BFD, "simulate", "-"],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert done.returncode == 1
    out = [json.loads(line) for line in done.stdout.splitlines()]
    assert [r.get("speed_kmh") for r in out] == [120.0, None, 90.0]
    assert out[1]["line"] == 2 and "not valid JSON" in out[1]["error"]
    assert done.stderr.startswith("bfd simulate: line 2: not valid JSON")
