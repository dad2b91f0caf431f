import os
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).parent
sys.path.insert(0, str(TESTS))  # the oracle and helpers live beside the tests

SHARED_DATA = TESTS.parent.parent / "shared" / "data"
REQUIRE_SHARED = "AKFS_REQUIRE_SHARED_DATA"  # .ci/run sets it: there the fixtures must be present


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real third-party files in ../shared/data: tests that need them skip on a clone that
    has none beside it, and fail where REQUIRE_SHARED is set (CI)."""
    if not SHARED_DATA.is_dir():
        message = f"shared data not found at {SHARED_DATA} (real ROS logs and TUM trajectories)"
        if os.environ.get(REQUIRE_SHARED):
            pytest.fail(f"{message}; {REQUIRE_SHARED} is set")
        pytest.skip(message)
    return SHARED_DATA
