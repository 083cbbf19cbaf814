"""Regenerate examples/paper-crossing.json: the paper's bridge and truck at 72 km/h on a synthetic
road of the paper's artificial class 'B' (G_d(n0) = 32e-6 m^3, w = 2), 0.3 m tyre filter, 50 m approach."""

import json
from pathlib import Path

from app.physics.synthesis import synthesize_profile

profile = synthesize_profile(60.0, roughness=32e-6, seed=2007, x0_m=-50.0)
example = {
    "bridge": {
        "name": "paper 10 m slab",
        "span_m": 10.0,
        "first_frequency_hz": 10.0,
        "mass_per_length_kg_m": 17125.0,
        "damping_ratio": 0.015,
        "n_modes": 6,
    },
    "vehicle": "harris2007-5axle",
    "speed_kmh": 72.0,
    "damping_kns_m": [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0],
    "profile": {
        "x0_m": profile.x0_m,
        "dx_m": profile.dx_m,
        "elevation_m": [round(float(e), 7) for e in profile.elevation_m],
    },
}
Path(__file__).with_name("paper-crossing.json").write_text(json.dumps(example, indent=1) + "\n")
