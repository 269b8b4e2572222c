"""Shared fixtures: seeded generators and the two design configurations the issue names."""

import numpy as np
import pytest

from ramdesign.config import DesignConfig

ALT = dict(edge_mm=80.0, marker_mm=62.0, dictionary="DICT_6X6_250", first_id=20, paper="letter")


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(params=["default", "alt"])
def any_config(request) -> DesignConfig:
    return (DesignConfig() if request.param == "default" else DesignConfig(**ALT)).validate()
