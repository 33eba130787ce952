"""Shared fixtures: seeded rng, Agg backend, hypothesis profiles (derandomized for CI)."""

import os

# every kernel compiled from its first call (not only once it pays, fglocal.core.compiled), so that the
# tests of the compiled forms against their numpy references compare the two; subprocesses inherit it
os.environ["FGLOCAL_COMPILED"] = "always"

import matplotlib  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

matplotlib.use("Agg")

settings.register_profile("ci", derandomize=True, deadline=None, max_examples=25, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", deadline=None, max_examples=60)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
