"""Fuzz suite settings: deterministic hypothesis runs (no example database), a case counter.

Every generated input calls :func:`fuzz_common.count`; the terminal summary prints the total,
so the suite's size (issue 10 asks for at least 1,000 cases) is measured, not assumed.
"""

from __future__ import annotations

import fuzz_common
from hypothesis import HealthCheck, settings

settings.register_profile(
    "coisac-fuzz",
    deadline=None,
    derandomize=True,  # the same cases on every run (CI is reproducible)
    database=None,  # nothing written to .hypothesis/
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow, HealthCheck.data_too_large],
)


def pytest_terminal_summary(terminalreporter):
    if fuzz_common.CASES:
        by_kind = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.CASES.items()))
        total = sum(fuzz_common.CASES.values())
        terminalreporter.write_line(f"fuzz: {total} generated cases ({by_kind})")
        ok = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.ACCEPTED.items()))
        terminalreporter.write_line(f"fuzz: accepted as valid (and checked): {ok}")
