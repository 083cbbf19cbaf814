"""Damping nodes: how many, in which variable: `.venv/bin/python benchmarks/dae_damping_nodes.py`.

For four roads (ISO A, C, D and G_d(n0) = 64e-6 m^3) at 61, 90 and 118 km/h, full simulations at
41 dampings over 5-45 kNs/m are compared with the polynomial interpolation of full simulations at
P Chebyshev-Lobatto nodes placed in a variable t(c): c itself, log c, and the Moebius variable
c/(c + c_ref) the response sets use (c_ref = 10 kNs/m).  Prints the worst |DAE error| over the
roads and the 41 dampings for each variable and P: the interpolation error alone, with no speed
interpolation and no storage rounding.  About 1.5 minutes.
"""

# first: one BLAS thread, for this process and those it starts, before numpy loads
import _common  # noqa: F401

# isort: split

import numpy as np
from numpy.polynomial import chebyshev

from app.physics.beam import Bridge
from app.physics.crossing import Crossing, ProfileRoad, simulate_crossing
from app.physics.presets import build_vehicle
from app.physics.synthesis import synthesize_profile

VARIABLES = {
    "c": (lambda c: c, lambda t: t),
    "log c": (np.log, np.exp),
    "c/(c+10)": (lambda c: c / (c + 10.0), lambda t: 10.0 * t / (1.0 - t)),
}


def main() -> None:
    truck, bridge = build_vehicle("harris2007-5axle"), Bridge()
    roads = [
        synthesize_profile(61.0, roughness=r, seed=s, x0_m=-50.0)
        for r, s in (("A", 3), ("C", 11), ("D", 12), (64e-6, 13))
    ]
    road = ProfileRoad.from_arrays(-50.0, 0.1, np.stack([p.elevation_m for p in roads], axis=1))
    fine = np.linspace(5.0, 45.0, 41)
    counts = (5, 7, 9, 11)
    worst = {(name, p): 0.0 for name in VARIABLES for p in counts}
    for v in (61.0, 90.0, 118.0):
        crossing = Crossing(v, start_x_m=-50.0)
        exact = simulate_crossing(truck, bridge, crossing, road, fine * 1e3, detail=False)
        m_exact = exact.midspan_moment_nm / exact.m0_nm
        for name, (f, finv) in VARIABLES.items():
            a, b = f(5.0), f(45.0)
            for p in counts:
                t_nodes = -np.cos(np.pi * np.arange(p) / (p - 1))
                nodes = finv(a + (b - a) * (t_nodes + 1.0) / 2.0)
                at_nodes = simulate_crossing(truck, bridge, crossing, road, nodes * 1e3, detail=False)
                m_nodes = at_nodes.midspan_moment_nm / at_nodes.m0_nm
                coef = np.linalg.solve(chebyshev.chebvander(t_nodes, p - 1), m_nodes.reshape(p, -1))
                t_fine = 2.0 * (f(fine) - a) / (b - a) - 1.0
                m_fine = (chebyshev.chebvander(t_fine, p - 1) @ coef).reshape(m_exact.shape)
                err = float(np.abs(m_fine.max(axis=1) - m_exact.max(axis=1)).max())
                worst[(name, p)] = max(worst[(name, p)], err)
        print(f"{v:.0f} km/h done", flush=True)
    print("| variable | " + " | ".join(f"P = {p}" for p in counts) + " |")
    print("|---|" + "---|" * len(counts))
    for name in VARIABLES:
        print(f"| {name} | " + " | ".join(f"{worst[(name, p)]:.1e}" for p in counts) + " |")


if __name__ == "__main__":
    main()
