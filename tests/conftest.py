from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"


@pytest.fixture
def shared_data():
    """Path to ../shared/data; skips when absent (a user's machine)."""
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip("../shared/data is not present (only on the project's machines)")
    return d.resolve()


def sphere_points(n, rng, radius=1.0):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return radius * v, v
