"""Shared fixtures."""

from __future__ import annotations

import numpy as np
import pytest

from tests.support import NYU_FRAMES, load_nyu_frame


@pytest.fixture(params=NYU_FRAMES, ids=lambda i: f"nyu{i:04d}")
def nyu_frame(request) -> tuple[np.ndarray, np.ndarray]:
    return load_nyu_frame(request.param)
