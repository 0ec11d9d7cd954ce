"""Shared pytest configuration: hypothesis profiles sized for a 2-core CI machine."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as train.py: single-threaded BLAS for pycma

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("thorough", max_examples=1000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
