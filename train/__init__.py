"""Training entry points (issue 5)."""

__all__: list[str] = []
