"""`bfd simulate` as a user runs it: the installed console script, from another directory."""

import functools
import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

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
