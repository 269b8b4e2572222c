"""Shared fixtures: seeded generators, the two design configurations the issue names, and the default
design built once per session (its CAD takes seconds)."""

import signal

import numpy as np
import pytest

# The interrupt tests send SIGINT and expect it handled as from a terminal. Started from a background shell
# (CI runners, nohup), this process inherits SIGINT ignored, and every command it starts would too (an
# ignored signal survives exec, and Python then keeps it ignored): a handler here is reset to the default in
# each child instead.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

from ramdesign.config import DesignConfig

ALT = dict(edge_mm=80.0, marker_mm=62.0, dictionary="DICT_6X6_250", first_id=20, paper="letter")


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(params=["default", "alt"])
def any_config(request) -> DesignConfig:
    return (DesignConfig() if request.param == "default" else DesignConfig(**ALT)).validate()


@pytest.fixture(scope="session")
def default_design(tmp_path_factory):
    """(config, output folder, summary) of ``ram design`` with the defaults, built once per test process."""
    from ramdesign.design_cmd import run_design

    cfg = DesignConfig().validate()
    out = tmp_path_factory.mktemp("default_design") / "design"
    return cfg, out, run_design(cfg, out, quiet=True)
