"""The physics of CoISAC: pure, vectorized numpy functions (the single source of truth).

Modules: :mod:`geometry` (distances, direction cosines, steering vectors, codebook, the
phase-form Fejer kernel), :mod:`comm` (gains, SINR, rates), :mod:`sensing` (beam and radar
gains, sensing SINR, MI), :mod:`constraints` (feasibility of (P1)), :mod:`gradients`
(Section III-C), :mod:`metrics` (one plan's figures of merit), :mod:`stochastic` (a plan under a random
channel, :mod:`channels`). Every public name of those
modules (their ``__all__``) is re-exported here; tests/unit/test_physics_exports.py keeps it so.
"""

from coisac_env.physics.comm import (
    best_server_mask,
    channel_gains,
    comm_sinr,
    path_gain,
    signal_interference,
    slot_rates,
    uav_rates,
)
from coisac_env.physics.constraints import (
    CONSTRAINTS,
    NON_FINITE,
    POS_TOL_M,
    REL_TOL,
    Violation,
    budget_met,
    check_constraints,
)
from coisac_env.physics.geometry import (
    FEJER_TAYLOR_BELOW,
    Codebook,
    SlotGeometry,
    array_gain,
    array_gain_from_phases,
    axis_phases,
    codebook_angles,
    codebook_cosines,
    codebook_directions,
    direction_cosines,
    direction_phases,
    fejer,
    fejer_from_phases,
    sine_weights,
    slant_distance,
    slot_geometry,
    steering_vector,
)
from coisac_env.physics.gradients import (
    direction_cosine_jacobian,
    directional_gain_and_grad,
    directional_gain_gradient,
    fejer_derivative,
    mrt_directional_gain_and_grad,
    mrt_gain_and_grad,
    radar_terms_and_grad,
    steering_vector_jacobian,
)
from coisac_env.physics.metrics import (
    Evaluation,
    evaluate,
    flat_beams,
)
from coisac_env.physics.sensing import (
    SensingCoefficients,
    beam_gains,
    radar_gains,
    radar_mi,
    sensing_coefficients,
    sensing_sinr,
    slot_mi,
)
from coisac_env.physics.stochastic import StochasticEvaluation, draw_metrics, evaluate_draws, mean_interval

__all__ = [
    "CONSTRAINTS",
    "NON_FINITE",
    "Codebook",
    "Evaluation",
    "FEJER_TAYLOR_BELOW",
    "POS_TOL_M",
    "REL_TOL",
    "SensingCoefficients",
    "SlotGeometry",
    "Violation",
    "array_gain",
    "array_gain_from_phases",
    "sine_weights",
    "axis_phases",
    "beam_gains",
    "best_server_mask",
    "budget_met",
    "channel_gains",
    "check_constraints",
    "codebook_angles",
    "codebook_cosines",
    "codebook_directions",
    "comm_sinr",
    "direction_cosine_jacobian",
    "direction_cosines",
    "direction_phases",
    "draw_metrics",
    "directional_gain_and_grad",
    "directional_gain_gradient",
    "evaluate",
    "fejer",
    "fejer_derivative",
    "fejer_from_phases",
    "flat_beams",
    "StochasticEvaluation",
    "evaluate_draws",
    "mean_interval",
    "mrt_directional_gain_and_grad",
    "mrt_gain_and_grad",
    "path_gain",
    "radar_gains",
    "radar_mi",
    "radar_terms_and_grad",
    "sensing_coefficients",
    "sensing_sinr",
    "signal_interference",
    "slant_distance",
    "slot_geometry",
    "slot_mi",
    "slot_rates",
    "steering_vector",
    "steering_vector_jacobian",
    "uav_rates",
]
