"""`bfd reproduce` on a small response set (70-74 km/h): the report is written, its plots are PNGs,
and its numbers hold together (the default size is timed in benchmarks/README.md)."""

import re
import subprocess
import sys

import numpy as np
import pytest

from app.physics.beam import Bridge
from app.physics.crossing import ProfileRoad, simulate_crossing
from app.physics.dae import dae_curve, simulation_inputs
from app.physics.presets import build_vehicle
from app.physics.response_codec import decode_set, encode_set
from app.physics.responses import ResponseGrid, compute_response_set
from app.service.reproduce import ReportSize, profiles, run


@pytest.fixture(scope="module")
def small_set_file(tmp_path_factory, truck, paper_bridge):
    grid = ResponseGrid(speed_min_kmh=70.0, speed_max_kmh=74.0, n_speeds=3)
    path = tmp_path_factory.mktemp("set") / "set.bfdrs"
    path.write_bytes(encode_set(compute_response_set(truck, paper_bridge, grid), "float32"))
    return path


# The sweep c_hat is measured against: every 2 kNs/m (a c_hat in the wrong basin), and points
# 0.05 and 0.25 kNs/m either side of every profile's c_hat (a c_hat beside the minimum: the DAF is a
# maximum over time, so near its minimum it is often V-shaped, with slopes of ~5e-3 per kNs/m).
REGRET_SWEEP_KNS_M = np.linspace(5.0, 45.0, 21)
REGRET_OFFSETS_KNS_M = np.array([-0.25, -0.05, 0.05, 0.25])
# c_hat minimises the DAE, which is within e of the DAF, so its regret is at most 2e; here e reaches
# 6.1e-4 (ISO-D at 72 km/h, between the small set's speed nodes, 2.8 % apart), yet the regret
# measured against the sweep is at most 6.2e-5 (the same case) and 0 to 2e-5 elsewhere: the bound
# sits just above that.
MAX_REGRET = 1e-4


def _regret_and_table(rs, items, speeds):
    """Per profile: the largest regret over the speeds, DAF(c_hat) - min over the sweep (full
    simulations on the set's knots and time steps, all profiles as road columns of one run per
    speed), and the maxima over the speeds of the DAF at c_hat and at the passive 10 kNs/m."""
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    labels = list(items)
    regret = dict.fromkeys(labels, -np.inf)
    bf, passive = dict.fromkeys(labels, -np.inf), dict.fromkeys(labels, -np.inf)
    for v in speeds:
        inputs = [simulation_inputs(truck, bridge, rs, items[label][1], float(v)) for label in labels]
        crossing, first = inputs[0]
        assert all(c == crossing for c, _ in inputs)
        road = ProfileRoad.from_arrays(
            first.x0_m, first.dx_m, np.concatenate([r.elevation_m for _, r in inputs], axis=1)
        )
        c_hat = np.array([dae_curve(rs, items[label][1], float(v)).optimal_damping_kns_m for label in labels])
        near = np.clip(c_hat[:, None] + REGRET_OFFSETS_KNS_M, 5.0, 45.0).ravel()
        cs = np.unique(np.concatenate([REGRET_SWEEP_KNS_M, [10.0], c_hat, near]))
        daf = simulate_crossing(truck, bridge, crossing, road, cs * 1e3, detail=False).daf  # (c, profile)
        for k, label in enumerate(labels):
            at = daf[np.searchsorted(cs, c_hat[k]), k]
            regret[label] = max(regret[label], at - daf[:, k].min())
            bf[label] = max(bf[label], at)
            passive[label] = max(passive[label], daf[np.searchsorted(cs, 10.0), k])
    return regret, bf, passive


def test_report_is_written_and_consistent(tmp_path, small_set_file):
    size = ReportSize(seeds=1, ensemble_seeds=4, speed_step_kmh=2.0, sweep_points=9)
    report = run(tmp_path, small_set_file, size)
    text = report.read_text()
    for png in (
        "fig6_dae_daf_72kmh.png",
        "fig8_smooth.png",
        "fig9_rough.png",
        "profiles.png",
        "ensemble.png",
    ):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert png in text
    rows = re.findall(
        r"^\| (smooth|AR\d-\d|ISO-[A-D]) \|.*\| ([\d.]+) \| ([\d.]+) \| (-?[\d.]+) % \| (-?[\d.]+) % \|",
        text,
        re.M,
    )
    assert [r[0] for r in rows] == ["smooth", "AR1-1", "AR2-1", "ISO-A", "ISO-B", "ISO-C", "ISO-D"]
    rs = decode_set(small_set_file.read_bytes())
    regret, bf_sim, passive_sim = _regret_and_table(rs, profiles(size), [70.0, 72.0, 74.0])
    assert max(regret.values()) <= MAX_REGRET, regret
    for label, passive, bf, daf_red, inc_red in rows:
        passive, bf = float(passive), float(bf)
        # the table holds those simulations' maxima over the speeds, rounded to 1e-3
        assert (passive, bf) == (
            pytest.approx(passive_sim[label], abs=5e-4 + 1e-12),
            pytest.approx(bf_sim[label], abs=5e-4 + 1e-12),
        )
        # the table's DAFs are rounded to 1e-3: the percentages recomputed from them carry that
        assert float(daf_red) == pytest.approx(100 * (passive - bf) / passive, abs=0.11)
        assert float(inc_red) == pytest.approx(
            100 * (passive - bf) / (passive - 1), abs=0.05 + 100 * 1e-3 / (passive - 1)
        )
    assert "NL1" in text and "11.7 %" in text  # the paper's numbers are set beside ours
    ensemble = re.findall(r"^\| (AR\d): G_d\(n0\) = [\d.]+e-6 m\^3 \| 4 \| ([\d.]+) \|", text, re.M)
    assert [e[0] for e in ensemble] == ["AR1", "AR2"]


def test_cli_reports_a_missing_set_in_one_line(tmp_path):
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "reproduce",
            "--out",
            str(tmp_path / "r"),
            "--set",
            str(tmp_path / "nope"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "no such file" in out.stderr


def test_cli_refuses_a_file_that_is_not_a_set(tmp_path):
    bad = tmp_path / "bad.bfdrs"
    bad.write_bytes(b"hello world, not a set")
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "reproduce", "--out", str(tmp_path / "r"), "--set", str(bad)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    last = out.stderr.strip().splitlines()[-1]  # after the progress line, one line of error
    assert out.returncode == 2 and last.startswith("bfd reproduce: error:") and "not a response set" in last


def test_an_unusable_set_is_refused_before_any_work(truck, paper_bridge):
    from app.physics.beam import Bridge
    from app.physics.presets import build_vehicle
    from app.physics.responses import ResponseError, empty_response_set
    from app.service.reproduce import check_usable

    grid = ResponseGrid(speed_min_kmh=70.0, speed_max_kmh=74.0, n_speeds=3)
    with pytest.raises(ResponseError, match="not for the paper's bridge and truck"):
        check_usable(empty_response_set(build_vehicle("quarter-car"), Bridge(), grid))
    with pytest.raises(ResponseError, match="incomplete"):
        check_usable(empty_response_set(truck, paper_bridge, grid))


def test_ride_sentence_follows_the_numbers():
    from app.service.reproduce import SpeedSweep, _ride_sentence

    sweep = SpeedSweep(*[np.array([60.0, 62.0])] * 9)
    rows = [
        {"label": "smooth", "tyre_change_pct": 40.0, "body_change_pct": 0.1},
        {"label": "AR1-1", "tyre_change_pct": 1.0, "body_change_pct": -1.5},
    ]
    calm = _ride_sentence(rows, {"smooth": sweep, "AR1-1": sweep})
    assert "never rises" in calm and "changes by at most +1.0 %" in calm and "rises by up to" not in calm
    rows[1] = {"label": "AR1-1", "tyre_change_pct": 19.0, "body_change_pct": 4.0}
    loud = _ride_sentence(rows, {"smooth": sweep, "AR1-1": sweep})
    assert "+4.0 % (AR1-1), more than the paper" in loud and "rises by up to +19.0 % (AR1-1)" in loud
    rows[1] = {"label": "AR1-1", "tyre_change_pct": 2.0, "body_change_pct": 1.5}
    assert "+1.5 % (AR1-1), close to the paper" in _ride_sentence(rows, {"smooth": sweep, "AR1-1": sweep})


def test_passive_ensemble_is_each_road_simulated_on_its_own(truck, paper_bridge):
    """The batched columns against one crossing per road, and the maximum over speeds."""
    from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
    from app.physics.synthesis import synthesize_profile
    from app.service.reproduce import passive_ensemble

    speeds = np.array([70.0, 90.0])
    batched = passive_ensemble(32e-6, 3, speeds, first_seed=77)
    x = -50.0 + 0.1 * np.arange(611)
    for k in range(3):
        e = synthesize_profile(61.0, roughness=32e-6, seed=77 + k, x0_m=-50.0).elevation_at(x)
        alone = max(
            simulate_crossing(
                truck,
                paper_bridge,
                Crossing(v, start_x_m=-50.0),
                ProfileRoad.from_arrays(-50.0, 0.1, e),
                [10e3],
            ).daf[0, 0]
            for v in speeds
        )
        assert batched[k] == pytest.approx(alone, abs=1e-12)


def test_ar2_roads_are_not_scaled_copies_of_ar1():
    """A seed fixes the phases: the same seed at twice the spectrum is sqrt(2) times the same road."""
    from app.service.reproduce import profiles

    items = profiles(ReportSize(seeds=2))
    for s in (1, 2):
        a, b = items[f"AR1-{s}"][1].elevation_m, items[f"AR2-{s}"][1].elevation_m
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.5


def test_ensemble_wording_follows_where_the_paper_falls():
    from app.service.reproduce import ensemble_lines

    around = {"AR1": np.linspace(1.0, 1.2, 101), "AR2": np.linspace(1.5, 2.0, 101)}
    text = "\n".join(ensemble_lines(around, 1.10))
    # 1.082 sits above 42 of the 101 AR1 values; 1.811 above 63 of AR2's
    assert "| 41.6 % |" in text and "| 62.4 % |" in text and "bulk" in text
    far = {"AR1": np.linspace(1.19, 1.5, 50), "AR2": np.linspace(1.3, 1.6, 50)}
    text = "\n".join(ensemble_lines(far, 1.10))
    assert "| 0.0 % |" in text and "| 100.0 % |" in text
    assert "AR1 and AR2 lie in the outer 5 %" in text
