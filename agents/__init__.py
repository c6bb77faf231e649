"""Policies: PPO factory, parameter-sharing adapter, heuristics, AO-SCA replay (issue 5)."""

__all__: list[str] = []
