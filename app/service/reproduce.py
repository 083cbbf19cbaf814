"""``bfd reproduce``: the paper's validation (section 5, Figs. 6, 8, 9 and Table 2) redone with BFD.

Writes a folder with ``report.md`` and PNG plots.  Every DAF in it comes from a full time-domain
simulation; the DAE engine only chooses ``c_hat``, exactly as a truck would use it.  Steps:

1. the default response set of the paper's bridge and truck (or one given with ``--set``),
   computed over two processes, and saved beside the report for the next run;
2. Fig. 6 analogue: DAE (from the set) and DAF (full simulations) against c_b at 72 km/h;
3. Figs. 8-9 analogues: c_hat and DAF against speed, passive vs bridge-friendly, on a smooth-ish
   and a rough profile;
4. Table 2 analogue over the paper's two artificial roughnesses (several seeds) and ISO A-D.
"""

from __future__ import annotations

import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.physics.beam import Bridge, static_midspan_moment_nm
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.dae import dae_curve, full_simulation
from app.physics.presets import build_vehicle
from app.physics.profile import RoadProfile
from app.physics.response_codec import decode_set, encode_set
from app.physics.responses import (
    ResponseError,
    ResponseGrid,
    ResponseSet,
    compute_block,
    empty_response_set,
    fingerprint,
)
from app.physics.synthesis import synthesize_profile

PRESET = "harris2007-5axle"
PASSIVE_KNS_M = 10.0
DRIVE_AXLE = 1  # contact index of axle 2, the one with the controllable damper
# The paper's Table 2 (NL1, NL2, SI1, SI2 measured; AR1, AR2 artificial)
PAPER_TABLE2 = {
    "NL1": (1.103, 1.091, 11.7),
    "NL2": (1.115, 1.096, 16.5),
    "SI1": (1.736, 1.535, 27.3),
    "SI2": (1.247, 1.207, 16.2),
    "AR1": (1.082, 1.066, 19.5),
    "AR2": (1.811, 1.481, 40.7),
}


@dataclass(frozen=True)
class ReportSize:
    """How much the report computes; the default finishes in a few minutes on 2 cores."""

    seeds: int = 3
    # roads per artificial spectrum for the passive-DAF distribution (about 10 s per 100 on 2 cores)
    ensemble_seeds: int = 400
    speed_step_kmh: float = 2.0
    sweep_points: int = 41


def _say(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def _block(args: tuple[ResponseGrid, int]):
    grid, i = args
    return compute_block(build_vehicle(PRESET), Bridge(), grid, i)


def response_set(path: Path | None, save_to: Path, workers: int = 2) -> ResponseSet:
    """Load the set at ``path`` or compute the default one (progress on stderr) and save it."""
    if path is not None:
        _say(f"response set: reading {path}")
        rs = decode_set(path.read_bytes())
        check_usable(rs)
        return rs
    grid = ResponseGrid()
    rs = empty_response_set(build_vehicle(PRESET), Bridge(), grid)
    t0 = time.perf_counter()
    _say(f"response set: {grid.n_speeds} speed nodes x {grid.n_dampings} dampings on {workers} processes")
    with ProcessPoolExecutor(workers) as pool:
        for n, block in enumerate(pool.map(_block, [(grid, i) for i in range(grid.n_speeds)]), 1):
            rs = rs.with_block(block)
            if n % 5 == 0 or n == grid.n_speeds:
                elapsed = time.perf_counter() - t0
                _say(
                    f"  {n}/{grid.n_speeds} speed nodes, {elapsed:.0f} s, "
                    f"about {elapsed / n * (grid.n_speeds - n):.0f} s left"
                )
    save_to.write_bytes(encode_set(rs, "float32"))
    _say(f"response set: saved to {save_to} (reuse with --set)")
    return rs


def check_usable(rs: ResponseSet) -> None:
    """Refuse, before any work, a set the report cannot use."""
    g = rs.grid
    if rs.model_fingerprint != fingerprint(build_vehicle(PRESET), Bridge()):
        raise ResponseError("the response set is not for the paper's bridge and truck")
    if not rs.complete:
        raise ResponseError(
            f"the response set is incomplete: speed nodes {rs.missing_speed_indices()} are missing"
        )
    if not g.speed_min_kmh <= 72.0 <= g.speed_max_kmh:
        raise ResponseError(
            f"the response set's {g.speed_min_kmh:g}-{g.speed_max_kmh:g} km/h must include 72 km/h"
        )
    if g.approach_m > 50.0:
        raise ResponseError(
            f"the response set's approach must be at most the report's 50 m, got {g.approach_m:g} m"
        )


def profiles(size: ReportSize) -> dict[str, tuple[str, RoadProfile]]:
    """Label -> (description, profile), all from x = -50 m to past the deck's end."""
    out: dict[str, tuple[str, RoadProfile]] = {
        "smooth": ("no roughness (the baseline)", RoadProfile(-50.0, 0.1, np.zeros(611)))
    }
    for name, gd, first_seed in (("AR1", 32e-6, 100), ("AR2", 64e-6, 300)):
        # AR2's seeds differ from AR1's: a seed fixes the phases, and the same seed would make each
        # AR2 road only sqrt(2) times its AR1 road
        for s in range(1, size.seeds + 1):
            out[f"{name}-{s}"] = (
                f"G_d(n0) = {gd * 1e6:g}e-6 m^3, seed {s}",
                synthesize_profile(61.0, roughness=gd, seed=first_seed + s, x0_m=-50.0),
            )
    for cls in "ABCD":
        out[f"ISO-{cls}"] = (
            f"ISO 8608 class {cls}, seed 1",
            synthesize_profile(61.0, roughness=cls, seed=201, x0_m=-50.0),
        )
    return out


ENSEMBLE_SPECTRA_M3 = {"AR1": 32e-6, "AR2": 64e-6}


def passive_ensemble(
    roughness_m3: float, n_seeds: int, speeds_kmh: np.ndarray, first_seed: int
) -> np.ndarray:
    """The maximum over ``speeds_kmh`` of the passive DAF on each of ``n_seeds`` roads of one
    spectrum, shape (n_seeds,).  The roads are columns of one simulation per speed (the system
    is linear, so each column is its own crossing, gravity included), on the report's knots."""
    x = -50.0 + 0.1 * np.arange(611)
    columns = np.stack(
        [
            synthesize_profile(61.0, roughness=roughness_m3, seed=first_seed + k, x0_m=-50.0).elevation_at(x)
            for k in range(n_seeds)
        ],
        axis=1,
    )
    road = ProfileRoad.from_arrays(-50.0, 0.1, columns)
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    best = np.full(n_seeds, -np.inf)
    for v in speeds_kmh:
        result = simulate_crossing(
            truck, bridge, Crossing(float(v), start_x_m=-50.0), road, [PASSIVE_KNS_M * 1e3], detail=False
        )
        best = np.maximum(best, result.daf[0])
    return best


@dataclass(frozen=True)
class SpeedSweep:
    speeds_kmh: np.ndarray
    c_hat_kns_m: np.ndarray
    dae_hat: np.ndarray
    daf_passive: np.ndarray
    daf_bf: np.ndarray
    rms_tyre_passive_n: np.ndarray
    rms_tyre_bf_n: np.ndarray
    rms_body_passive_m_s2: np.ndarray
    rms_body_bf_m_s2: np.ndarray


def speed_sweep(rs: ResponseSet, profile: RoadProfile, speeds_kmh: np.ndarray) -> SpeedSweep:
    """At each speed: c_hat from the DAE, then full simulations at passive and at c_hat."""
    vehicle, bridge = build_vehicle(PRESET), Bridge()
    cols: dict[str, list[float]] = {k: [] for k in SpeedSweep.__dataclass_fields__ if k != "speeds_kmh"}
    for v in speeds_kmh:
        result = dae_curve(rs, profile, float(v), passive_damping_kns_m=PASSIVE_KNS_M)
        c = result.optimal_damping_kns_m
        full = full_simulation(vehicle, bridge, rs, profile, float(v), [PASSIVE_KNS_M, c], detail=True)
        tyre = full.rms_dynamic_contact_force_n[:, DRIVE_AXLE, 0]
        body = full.rms_ride_acceleration_m_s2[:, 0]
        for key, value in (
            ("c_hat_kns_m", c),
            ("dae_hat", result.dae_optimal),
            ("daf_passive", full.daf[0, 0]),
            ("daf_bf", full.daf[1, 0]),
            ("rms_tyre_passive_n", tyre[0]),
            ("rms_tyre_bf_n", tyre[1]),
            ("rms_body_passive_m_s2", body[0]),
            ("rms_body_bf_m_s2", body[1]),
        ):
            cols[key].append(float(value))
    return SpeedSweep(np.asarray(speeds_kmh), **{k: np.asarray(v) for k, v in cols.items()})


def _plot_fig6(rs: ResponseSet, profile: RoadProfile, size: ReportSize, out: Path) -> dict[str, float]:
    import matplotlib.pyplot as plt

    vehicle, bridge = build_vehicle(PRESET), Bridge()
    result = dae_curve(rs, profile, 72.0)
    sweep = np.linspace(rs.grid.damping_min_kns_m, rs.grid.damping_max_kns_m, size.sweep_points)
    full = full_simulation(
        vehicle, bridge, rs, profile, 72.0, np.append(sweep, result.optimal_damping_kns_m), detail=True
    )
    daf, daf_at_c_hat = full.daf[:-1, 0], float(full.daf[-1, 0])
    # at c_hat: the axle forces on the deck when the static moment peaks, against their static values
    x = full.grid.front_x_m
    static = static_midspan_moment_nm(
        bridge.span_m, vehicle.static_contact_force_n, vehicle.contact_offset_m, x
    )
    n_static = int(np.argmax(static))
    axle_x = x[n_static] - vehicle.contact_offset_m
    on = (axle_x >= 0) & (axle_x <= bridge.span_m)
    forces = full.contact_force_n
    assert forces is not None  # detail=True
    force_ratio = float(forces[-1, n_static, on, 0].sum() / vehicle.static_contact_force_n[on].sum())
    n_peak = int(np.argmax(full.midspan_moment_nm[-1, :, 0]))
    j = int(np.argmin(daf))
    fig, ax = plt.subplots(figsize=(7, 4.2))
    ax.plot(result.damping_kns_m, result.dae, "-", color="tab:blue", label="DAE (response set)")
    ax.plot(sweep, daf, "+", color="tab:red", markersize=8, label="DAF (full simulation)")
    ax.axvline(result.optimal_damping_kns_m, color="tab:blue", ls=":", lw=1)
    ax.plot(
        [result.optimal_damping_kns_m],
        [result.dae_optimal],
        "o",
        color="tab:blue",
        label=f"DAE optimum {result.optimal_damping_kns_m:.1f} kNs/m",
    )
    ax.plot([sweep[j]], [daf[j]], "s", mfc="none", color="tab:red", label=f"DAF optimum {sweep[j]:.1f} kNs/m")
    ax.set_xlabel("drive-axle damping c_b [kNs/m]")
    ax.set_ylabel("DAF / DAE [-]")
    ax.set_title("Fig. 6 analogue: 72 km/h, G_d(n0) = 32e-6 m^3 profile")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return {
        "c_dae": result.optimal_damping_kns_m,
        "c_daf": float(sweep[j]),
        "max_err": float(np.abs(np.interp(sweep, result.damping_kns_m, result.dae) - daf).max()),
        "points": float(len(sweep)),
        "daf_at_c_hat": daf_at_c_hat,
        "force_ratio": force_ratio,
        "x_static_peak": float(x[n_static]),
        "x_peak": float(x[n_peak]),
        "static_at_peak": float(static[n_peak] / full.m0_nm),
        "dae_at_c_hat": result.dae_optimal,
    }


def moment_form_gap(rs: ResponseSet, profile: RoadProfile, speeds_kmh: np.ndarray) -> float:
    """Largest |DAF with the paper's (12) - DAF with (12')| over the speeds, passive damping."""
    vehicle, bridge = build_vehicle(PRESET), Bridge()
    gaps = [
        abs(
            full_simulation(vehicle, bridge, rs, profile, float(v), [PASSIVE_KNS_M]).daf[0, 0]
            - full_simulation(
                vehicle, bridge, rs, profile, float(v), [PASSIVE_KNS_M], moment_form="paper"
            ).daf[0, 0]
        )
        for v in speeds_kmh
    ]
    return float(max(gaps))


def _plot_sweep(sweep: SpeedSweep, title: str, out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a.plot(sweep.speeds_kmh, sweep.c_hat_kns_m, "o-", ms=3)
    a.set_ylabel("c_hat [kNs/m]")
    a.set_ylim(0, 50)
    a.grid(alpha=0.3)
    a.set_title(title)
    b.plot(sweep.speeds_kmh, sweep.daf_passive, "-", color="k", label="passive (10 kNs/m)")
    b.plot(sweep.speeds_kmh, sweep.daf_bf, "--", color="tab:green", label="bridge-friendly (c_hat)")
    b.set_xlabel("speed [km/h]")
    b.set_ylabel("DAF (full simulation)")
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def _plot_profiles(items: dict[str, tuple[str, RoadProfile]], out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(items), 1, figsize=(7, 1.3 * len(items)), sharex=True)
    for ax, (label, (_, p)) in zip(np.atleast_1d(axes), items.items(), strict=True):
        ax.plot(p.x_m, 1e3 * (p.elevation_m - p.elevation_m[0]), lw=0.8)
        ax.axvspan(0, 10, color="0.9")
        ax.set_ylabel("mm", fontsize=7)
        ax.text(0.01, 0.8, label, transform=ax.transAxes, fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("x [m] (deck shaded)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _plot_ensemble(ensembles: dict[str, np.ndarray], smooth_daf: float, out: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(ensembles), 1, figsize=(7, 2.4 * len(ensembles)), sharex=True)
    for ax, (name, values) in zip(np.atleast_1d(axes), ensembles.items(), strict=True):
        ax.hist(values, bins=40, color="0.6")
        ax.axvline(PAPER_TABLE2[name][0], color="C3", lw=2, label=f"the paper's {name}")
        ax.axvline(smooth_daf, color="C0", ls="--", label="smooth road")
        ax.set_ylabel("roads")
        ax.set_title(
            f"{name}: G_d(n0) = {ENSEMBLE_SPECTRA_M3[name] * 1e6:g}e-6 m^3, {values.size} roads", fontsize=9
        )
        ax.legend(fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("passive maximum DAF over the speed range (c_b = 10 kNs/m)")
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def run(out_dir: Path, set_path: Path | None = None, size: ReportSize = ReportSize()) -> Path:
    """Write the report into ``out_dir``; returns the path of report.md."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    rs = response_set(set_path, out_dir / "response-set.bfdrs")
    items = profiles(size)
    speeds = np.arange(rs.grid.speed_min_kmh, rs.grid.speed_max_kmh + 1e-9, size.speed_step_kmh)
    _plot_profiles(items, out_dir / "profiles.png")
    _say("fig. 6 analogue: DAE and DAF against c_b at 72 km/h")
    fig6 = _plot_fig6(rs, items["AR1-1"][1], size, out_dir / "fig6_dae_daf_72kmh.png")
    sweeps: dict[str, SpeedSweep] = {}
    for n, (label, (_, p)) in enumerate(items.items(), 1):
        _say(
            f"speed sweep {n}/{len(items)}: {label}, {len(speeds)} speeds, "
            "full simulations at 10 kNs/m and c_hat"
        )
        sweeps[label] = speed_sweep(rs, p, speeds)
    _plot_sweep(
        sweeps["AR1-1"], "Fig. 8 analogue: smooth-ish road (G_d(n0) = 32e-6 m^3)", out_dir / "fig8_smooth.png"
    )
    _plot_sweep(sweeps["ISO-C"], "Fig. 9 analogue: rough road (ISO 8608 class C)", out_dir / "fig9_rough.png")
    _say("moment form: the paper's (12) against (12') on the rough road")
    gap_speeds = speeds[::5]
    gap = moment_form_gap(rs, items["ISO-C"][1], gap_speeds)
    ensembles: dict[str, np.ndarray] = {}
    for n, (name, gd) in enumerate(ENSEMBLE_SPECTRA_M3.items()):
        _say(f"passive DAF on {size.ensemble_seeds} roads of G_d(n0) = {gd * 1e6:g}e-6 m^3")
        ensembles[name] = passive_ensemble(gd, size.ensemble_seeds, speeds, 1000 + 10_000 * n)
    _plot_ensemble(ensembles, float(sweeps["smooth"].daf_passive.max()), out_dir / "ensemble.png")
    report = out_dir / "report.md"
    report.write_text(
        _markdown(rs, items, sweeps, fig6, (gap, gap_speeds), ensembles, time.perf_counter() - t0),
        encoding="utf-8",
    )
    _say(f"report: {report} ({time.perf_counter() - t0:.0f} s)")
    return report


def ensemble_lines(ensembles: dict[str, np.ndarray], smooth_daf: float) -> list[str]:
    """The passive-DAF distribution per artificial spectrum, the paper's value placed in it, and
    what that says, worded from the numbers."""
    lines = [
        "",
        "Passive maximum DAF over many roads of each artificial spectrum (same speeds, same knots),",
        "and where the paper's single realisation falls among them:",
        "",
        "| spectrum | roads | median | 10-90 % | min - max | the paper | share of roads at or below it |",
        "|---|---|---|---|---|---|---|",
    ]
    shares = {}
    for name, values in ensembles.items():
        paper = PAPER_TABLE2[name][0]
        shares[name] = float(np.mean(values <= paper))
        p10, p50, p90 = np.percentile(values, [10, 50, 90])
        lines.append(
            f"| {name}: G_d(n0) = {ENSEMBLE_SPECTRA_M3[name] * 1e6:g}e-6 m^3 | {values.size} | {p50:.3f} | "
            f"{p10:.3f} - {p90:.3f} | {values.min():.3f} - {values.max():.3f} | {paper:.3f} | "
            f"{100 * shares[name]:.1f} % |"
        )
    unusual = [n for n, share in shares.items() if share < 0.05 or share > 0.95]
    lines += [
        "",
        "The road adds to the moment linearly, with zero mean, so the expected maximum DAF over roads "
        f"cannot fall below the smooth road's ({smooth_daf:.3f} here). "
        + (
            f"The paper's {' and '.join(unusual)} {'lie' if len(unusual) > 1 else 'lies'} in the outer 5 % "
            "of our distribution, each a single road far from typical: the gap in the table above is "
            "what the choice of road gives, and needs no difference in the model to explain it."
            if unusual
            else "The paper's values lie within the bulk of our distribution."
        ),
        "",
        "![passive DAF over many roads](ensemble.png)",
    ]
    return lines


def _ride_sentence(rows: list[dict[str, float | str]], sweeps: dict[str, SpeedSweep]) -> str:
    """What the ride columns show, worded from the numbers."""
    # the smooth road's dynamic tyre force is tiny (bridge-induced only): its percentages say little
    rough = [r for r in rows if r["label"] != "smooth"]
    tyre = max(rough, key=lambda r: float(r["tyre_change_pct"]))
    body = max(rough, key=lambda r: abs(float(r["body_change_pct"])))
    b, t = float(body["body_change_pct"]), float(tyre["tyre_change_pct"])
    s = sweeps[str(tyre["label"])]
    soft = int((s.c_hat_kns_m < PASSIVE_KNS_M).sum())
    rise = max(rough, key=lambda r: float(r["body_change_pct"]))
    up = float(rise["body_change_pct"])
    text = (
        f"* Ride: the largest change of the RMS tractor-body acceleration is {b:+.1f} % ({body['label']}); "
    )
    if up > 0:
        text += (
            f"the largest rise is {up:+.1f} % ({rise['label']}), "
            + ("close to" if up <= 3.0 else "more than")
            + " the paper's 'up to 2.0 %'. "
        )
    else:
        text += "it never rises (the paper: up to 2.0 %). "
    if t > 5.0:
        text += (
            f"The RMS drive-axle tyre force, which the paper found largely unaffected, rises by up to "
            f"{t:+.1f} % ({tyre['label']}); there c_hat is below the passive 10 kNs/m at {soft} of "
            f"{len(s.speeds_kmh)} speeds, and a less damped drive axle hops more. "
        )
    else:
        text += (
            f"The RMS drive-axle tyre force changes by at most {t:+.1f} %, as unaffected as in the paper. "
        )
    return text + (
        "Our RMS is over the whole run (approach and deck); the paper does not say over what window it "
        "took its RMS. On the smooth road the dynamic tyre force comes only from the bridge's motion, so "
        "its percentage change is of a very small force."
    )


def _pct(new: float, old: float) -> float:
    return 100.0 * (new - old) / old


def table2_rows(
    items: dict[str, tuple[str, RoadProfile]], sweeps: dict[str, SpeedSweep]
) -> list[dict[str, float | str]]:
    rows: list[dict[str, float | str]] = []
    for label, (desc, _) in items.items():
        s = sweeps[label]
        passive, bf = float(s.daf_passive.max()), float(s.daf_bf.max())
        rows.append(
            {
                "label": label,
                "desc": desc,
                "daf_passive": passive,
                "daf_bf": bf,
                "daf_reduction_pct": -_pct(bf, passive),
                "increment_reduction_pct": 100.0 * (passive - bf) / (passive - 1.0)
                if passive > 1
                else float("nan"),
                "tyre_change_pct": _pct(float(s.rms_tyre_bf_n.max()), float(s.rms_tyre_passive_n.max())),
                "body_change_pct": _pct(
                    float(s.rms_body_bf_m_s2.max()), float(s.rms_body_passive_m_s2.max())
                ),
            }
        )
    return rows


def _markdown(
    rs: ResponseSet,
    items: dict[str, tuple[str, RoadProfile]],
    sweeps: dict[str, SpeedSweep],
    fig6: dict[str, float],
    moment_gap: tuple[float, np.ndarray],
    ensembles: dict[str, np.ndarray],
    seconds: float,
) -> str:
    rows = table2_rows(items, sweeps)
    inc = [float(r["increment_reduction_pct"]) for r in rows if r["label"] != "smooth"]
    inc = [x for x in inc if np.isfinite(x)] or [float("nan")]  # undefined where passive DAF <= 1

    def span(prefix: str) -> tuple[float, float]:
        values = [float(r["daf_passive"]) for r in rows if str(r["label"]).startswith(prefix)]
        return min(values), max(values)

    ar1, ar2 = span("AR1"), span("AR2")
    g = rs.grid
    lines = [
        "# BFD: the paper's validation reproduced",
        "",
        "Harris, OBrien & Gonzalez, *Reduction of bridge dynamic amplification through adjustment of",
        "vehicle suspension damping*, section 5, redone with this service's physics and DAE engine.",
        "The paper's 10 m, 10 Hz simply supported beam (17125 kg/m, 1.5 % damping, 6 modes) and its",
        "Table 1 tractor/semi-trailer; passive drive-axle damping 10 kNs/m; c_b limited to",
        f"{g.damping_min_kns_m:g}-{g.damping_max_kns_m:g} kNs/m; "
        f"speeds {g.speed_min_kmh:g}-{g.speed_max_kmh:g} km/h; "
        f"{g.approach_m:g} m approach. Every DAF below is from a full time-domain simulation; the",
        "response set only chooses c_hat, as it would for a truck.",
        "",
        f"Response set: {g.n_speeds} speed nodes x {g.n_dampings} damping nodes, "
        f"{rs.nbytes / 2**20:.0f} MiB in memory. "
        f"Report computed in {seconds:.0f} s.",
        "",
        "## Fig. 6 analogue: DAE and DAF against damping at 72 km/h",
        "",
        "![Fig. 6](fig6_dae_daf_72kmh.png)",
        "",
        f"The DAE curve picks c_hat = {fig6['c_dae']:.1f} kNs/m; the full simulations' best of the "
        f"{int(fig6['points'])}-point sweep is {fig6['c_daf']:.1f} kNs/m (the paper: 13.0 against 12.8 "
        "on its own test profile). The largest gap between the curve and the simulated points is "
        f"{fig6['max_err']:.1e}.",
        "",
        f"At c_hat the DAE is {fig6['dae_at_c_hat']:.4f} and the full simulation's DAF "
        f"{fig6['daf_at_c_hat']:.4f}"
        + (
            f": below 1. When the static moment peaks (front axle at x = {fig6['x_static_peak']:.1f} m) the "
            f"axles on the deck carry {100 * fig6['force_ratio']:.1f} % of their static load, and the "
            f"moment's own peak comes later, at x = {fig6['x_peak']:.1f} m, where the static moment is only "
            f"{fig6['static_at_peak']:.3f} M0: the dynamic loads and the influence line never line up to "
            "reach M0 (tests/test_crossing.py checks such a case)."
            if fig6["daf_at_c_hat"] < 1 and fig6["force_ratio"] < 1
            else (": below 1." if fig6["daf_at_c_hat"] < 1 else ".")
        ),
        "",
        "## Figs. 8 and 9 analogues: c_hat and DAF against speed",
        "",
        "![Fig. 8](fig8_smooth.png)",
        "",
        "![Fig. 9](fig9_rough.png)",
        "",
        "## Table 2 analogue: maximum DAF over the speed range",
        "",
        "Maximum over speeds every "
        f"{sweeps[next(iter(sweeps))].speeds_kmh[1] - sweeps[next(iter(sweeps))].speeds_kmh[0]:g} km/h. "
        "Ride columns: change of the maximum over speeds of the RMS dynamic tyre force of the drive",
        "axle and of the RMS tractor-body vertical acceleration, bridge-friendly against passive.",
        "",
        "| profile | roughness | DAF passive | DAF bridge-friendly | DAF reduction "
        "| dynamic increment removed | RMS drive-axle tyre force | RMS body acceleration |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['label']} | {r['desc']} | {r['daf_passive']:.3f} | {r['daf_bf']:.3f} | "
            f"{r['daf_reduction_pct']:.1f} % | {r['increment_reduction_pct']:.1f} % | "
            f"{r['tyre_change_pct']:+.1f} % | {r['body_change_pct']:+.1f} % |"
        )
    lines += [
        "",
        "The paper's Table 2, for comparison:",
        "",
        "| profile | DAF passive | DAF bridge-friendly | dynamic increment removed |",
        "|---|---|---|---|",
    ]
    for name, (p, b, d) in PAPER_TABLE2.items():
        lines.append(f"| {name} | {p:.3f} | {b:.3f} | {d:.1f} % |")
    smooth = float(rows[0]["daf_passive"])
    lines += ensemble_lines(ensembles, smooth)
    lines += [
        "",
        "![profiles](profiles.png)",
        "",
        "## How this compares with the paper, and why it differs",
        "",
        f"* On the rough roads (all but the smooth one) the bridge-friendly damping removes {min(inc):.1f} % "
        f"to {max(inc):.1f} % "
        "of the dynamic increment (the paper: 11.7 % to 40.7 %). Our passive maximum DAFs on the "
        f"G_d(n0) = 32e-6 m^3 roads above are {ar1[0]:.3f} to {ar1[1]:.3f} and on the 64e-6 m^3 roads "
        f"{ar2[0]:.3f} to {ar2[1]:.3f}, against the paper's AR1 1.082 and AR2 1.811; the smooth road "
        f"alone gives {smooth:.3f} (the paper's smooth-ish NL1: 1.103).",
        "* The measured profiles NL1, NL2, SI1 and SI2 are not available, so the table uses synthetic",
        "  roads. The paper's AR1 and AR2 are single realisations of their spectra, and a single",
        "  realisation's maximum DAF depends strongly on the seed: the distribution above, not a row",
        "  of ours, is what the paper's value can be set against.",
        "* Our profiles are tyre-enveloped with the 0.3 m moving average, as the paper's are (its §3.3,",
        "  base length 0.3 m).",
        "* Moment: this service uses the mode-acceleration form with the modal damping term (12'),",
        "  where the paper's (12) drops it; on the class C road the two DAFs differ by at most "
        f"{moment_gap[0]:.1e} (at {', '.join(f'{v:g}' for v in moment_gap[1])} km/h, passive damping), "
        + (
            "small beside the differences above."
            if moment_gap[0] < 0.01
            else "which accounts for part of the differences above."
        ),
        "* The optimum often lies at a bound of the damper's range: there the DAF keeps falling towards",
        "  the bound in the full simulation as well (tests/test_dae.py checks this), i.e. a wider damper",
        "  range would help more. The paper's Figs. 8-9 show the same jumps between the bounds.",
        _ride_sentence(rows, sweeps),
        "",
    ]
    return "\n".join(lines)
