"""Shared test settings: hypothesis profiles (few examples by default, many with
``HYPOTHESIS_PROFILE=slow``)."""

import os

from hypothesis import HealthCheck, settings

_QUIET = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
settings.register_profile("default", max_examples=25, deadline=None,
                          suppress_health_check=_QUIET)
settings.register_profile("slow", max_examples=400, deadline=None,
                          suppress_health_check=_QUIET)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
