import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
YCB = SHARED / "assets" / "ycb"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def ycb_mesh_path(name: str = "006_mustard_bottle") -> Path:
    path = YCB / name / f"{name}.obj"
    if not path.is_file():
        pytest.skip(f"YCB scan not found at {path}")
    return path
