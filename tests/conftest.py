"""Shared pytest configuration: the hypothesis profiles of the suite.

``ci`` is deterministic and prints reproduction blobs; ``dev`` explores more, randomly; ``deep``
(nightly: ``--hypothesis-profile=deep``, see docs/reliability.md) draws ten times as many
examples as ``dev``, with a fresh random seed each run.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci",
    derandomize=True,
    deadline=None,
    print_blob=True,
    max_examples=40,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", deadline=None, max_examples=100, print_blob=True)
settings.register_profile(
    "deep",
    derandomize=False,
    deadline=None,
    print_blob=True,
    max_examples=1000,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
