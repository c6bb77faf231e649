"""The schemes: the paper's proposed one, its four benchmarks, and ours.

A scheme is a :class:`SchemeConfig`: which blocks of the alternating loop it runs and which
variables it fixes (:mod:`optimizer.schemes.base`). The paper's five are in
:mod:`optimizer.schemes.paper`; :mod:`optimizer.schemes.nearest_hover` adds ``bs-hover``, a
fixed go-and-hover path, to show that a new benchmark is one file (``docs/extending.md``).
"""

from __future__ import annotations

from optimizer.schemes.base import SCHEMES, SchemeConfig, register_scheme

# Each module registers its schemes on import; the paper's first, so listings keep its order.
# isort: split
from optimizer.schemes import paper  # noqa: F401

# isort: split
from optimizer.schemes import nearest_hover  # noqa: F401

#: The paper's Section IV-B schemes, in its order (tables and figures that reproduce the paper use these).
PAPER_SCHEMES = ("proposed", "static", "uniform-power", "uniform-time", "best-server")

__all__ = ["SchemeConfig", "SCHEMES", "PAPER_SCHEMES", "register_scheme"]
