"""The one version source: ``pyproject.toml`` reads it (setuptools dynamic metadata),
``coisac --version`` prints it, and ``CITATION.cff`` must repeat it (a test checks)."""

__version__ = "0.1.0"
