"""Learned-versus-oracle evaluation (issue 5)."""

__all__: list[str] = []
