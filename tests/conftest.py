import os

# Many small matrix products on 2 cores: BLAS threads only thrash (style.md). Before numpy loads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

from app.physics.beam import Bridge  # noqa: E402
from app.physics.presets import build_vehicle  # noqa: E402


@pytest.fixture(scope="session")
def truck():
    """The paper's Table 1 tractor/semi-trailer."""
    return build_vehicle("harris2007-5axle")


@pytest.fixture(scope="session")
def paper_bridge():
    """The paper's 10 m, 10 Hz, 17125 kg/m, 1.5 % beam with 6 modes."""
    return Bridge()
