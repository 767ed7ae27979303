import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"

# Property tests and fuzz targets: seeded (derandomize), a few hundred cases in the normal run;
# `pytest --fuzz` (or SUPERLIDAR_FUZZ=1) selects the long profile.
_COMMON = dict(derandomize=True, deadline=None, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.function_scoped_fixture])
settings.register_profile("default", max_examples=200, **_COMMON)
settings.register_profile("fuzz", max_examples=5000, **_COMMON)


def pytest_addoption(parser):
    parser.addoption("--fuzz", action="store_true", default=False,
                     help="run the property tests and fuzz targets with the long profile")


def pytest_configure(config):
    fuzz = config.getoption("--fuzz") or os.environ.get("SUPERLIDAR_FUZZ", "") not in ("", "0")
    settings.load_profile("fuzz" if fuzz else "default")


@pytest.fixture(scope="session")
def real_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared real data not found at {SHARED_DATA}")
    return SHARED_DATA
