"""Fuzz suite: a case counter in the terminal summary (settings: :func:`fuzz_common.fuzz`).

Every generated input calls :func:`fuzz_common.count`; the summary prints the total, so the
suite's size (issue 10 asks for at least 1,000 cases) is measured, not assumed.
"""

from __future__ import annotations

import fuzz_common


def pytest_terminal_summary(terminalreporter):
    if fuzz_common.CASES:
        by_kind = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.CASES.items()))
        total = sum(fuzz_common.CASES.values())
        terminalreporter.write_line(f"fuzz: {total} generated cases ({by_kind})")
        ok = ", ".join(f"{k} {v}" for k, v in sorted(fuzz_common.ACCEPTED.items()))
        terminalreporter.write_line(f"fuzz: accepted as valid (and checked): {ok}")
