"""The small training setup the training tests share: an 8-slot paper-1 scenario with a 3 x 4
codebook, as CLI words (``SMALL``) and as a Scenario (:func:`small`), and a tiny PPO (``TINY``)."""

from __future__ import annotations

from coisac_env.scenario import get_scenario

SMALL = ["--scenario", "paper-1", "--mi-min", "6", "--set", "num_slots=8", "--set", "codebook.q=3",
         "--set", "codebook.l=4"]  # fmt: skip
TINY = ["--n-envs", "2", "--hp", "n_steps=64", "--hp", "batch_size=64", "--hp", "n_epochs=2"]


def small():
    """The scenario ``SMALL`` names."""
    return get_scenario("paper-1", **{"num_slots": 8, "mi_min_bits": 6.0, "codebook.q": 3, "codebook.l": 4})
