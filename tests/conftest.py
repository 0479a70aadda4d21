"""Shared fixtures of the test suite (tests/ mirrors the package: tests/twin/ for
magprobe.twin, tests/control/ for magprobe.control, ...; root-level modules are tested
at the top level), and the hypothesis profiles (few, fixed examples by default, many
fresh ones with ``HYPOTHESIS_PROFILE=slow``)."""

import os

import pytest
from hypothesis import HealthCheck, settings

import magprobe as mp

# The stages pick the compiled loop (magprobe.experiments.common.loop_engine), whose kernel
# takes tens of seconds to compile on a fresh machine (then numba's cache serves it): the
# default suite keeps them on the Python loop; the
# slow tests in tests/experiments/test_stage_engines.py run both engines.
os.environ.setdefault("MAGPROBE_LOOP_ENGINE", "python")


@pytest.fixture(scope="session")
def model():
    """The seed's hexapole (nominal K_I, b = 0) with the linear M-450 bead, currents,
    actuation frame."""
    return mp.ForceModel(mp.Actuator.hexapole(), mp.Bead.m450())


@pytest.fixture(scope="session")
def controller_force_model():
    """The model a controller uses on the twin: nominal hexapole, linear bead, camera
    frame {m} (:func:`magprobe.experiments.common.controller_model`)."""
    from magprobe.experiments.common import controller_model
    return controller_model()


@pytest.fixture
def fast_twin_config():
    """The 1606 Hz twin of the seed in fast mode (one bead step per camera period)."""
    return mp.TwinConfig.seed_1606(mode="fast")


_QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
# default: derandomized, so that a CI run is reproducible (the same examples every run);
# the slow profile searches afresh each time
settings.register_profile("default", max_examples=25, deadline=None, derandomize=True,
                          suppress_health_check=_QUIET)
settings.register_profile("slow", max_examples=400, deadline=None,
                          suppress_health_check=_QUIET)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
