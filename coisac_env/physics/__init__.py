"""The physics of CoISAC: pure, vectorized numpy functions (the single source of truth).

Modules: :mod:`geometry` (distances, direction cosines, steering vectors, codebook),
:mod:`comm` (gains, SINR, rates), :mod:`sensing` (beam and radar gains, sensing SINR, MI),
:mod:`constraints` (feasibility of (P1)), :mod:`gradients` (Section III-C),
:mod:`metrics` (one plan's figures of merit).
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
from coisac_env.physics.constraints import CONSTRAINTS, Violation, check_constraints
from coisac_env.physics.geometry import (
    array_gain,
    codebook_angles,
    codebook_cosines,
    direction_cosines,
    fejer,
    slant_distance,
    steering_vector,
)
from coisac_env.physics.gradients import (
    direction_cosine_jacobian,
    directional_gain_and_grad,
    directional_gain_gradient,
    fejer_derivative,
    steering_vector_jacobian,
)
from coisac_env.physics.metrics import Evaluation, evaluate, flat_beams
from coisac_env.physics.sensing import (
    SensingCoefficients,
    beam_gains,
    radar_gains,
    radar_mi,
    sensing_coefficients,
    sensing_sinr,
    slot_mi,
)

__all__ = [
    "CONSTRAINTS",
    "Evaluation",
    "SensingCoefficients",
    "Violation",
    "array_gain",
    "beam_gains",
    "best_server_mask",
    "channel_gains",
    "check_constraints",
    "codebook_angles",
    "codebook_cosines",
    "comm_sinr",
    "direction_cosine_jacobian",
    "direction_cosines",
    "directional_gain_and_grad",
    "directional_gain_gradient",
    "evaluate",
    "fejer",
    "fejer_derivative",
    "flat_beams",
    "path_gain",
    "radar_gains",
    "radar_mi",
    "sensing_coefficients",
    "sensing_sinr",
    "signal_interference",
    "slant_distance",
    "slot_mi",
    "slot_rates",
    "steering_vector",
    "steering_vector_jacobian",
    "uav_rates",
]
