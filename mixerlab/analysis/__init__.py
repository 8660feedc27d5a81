"""Post-processing of MixerLab frames: colour labels, mixing indices, kinematics, signals.

Pure numpy; every function takes plain arrays (positions (N, 3) [m], velocities (N, 3) [m/s],
labels (N,) int). Conventions: the mixer axis is the z axis through (0, 0), the floor is z = 0.
"""
from .kinematics import (
    angular_velocity_profile,
    centroid_radius_in_diameters,
    centroids,
    core_layer_profile,
    knight_omega,
    turning_rate,
)
from .labels import annulus_labels, layer_labels, quadrant_labels
from .mixing import (
    MixingState,
    exponential_mixing_constant,
    mixing_rate,
    mixing_state,
    random_cov_estimate,
    rate_per_revolution,
    segregated_cov,
)
from .signals import as_impeller_multiple, dominant_frequency
from mixerlab.settings.units import rad_s_to_rpm, rpm_to_rad_s

__all__ = [
    "MixingState",
    "angular_velocity_profile",
    "annulus_labels",
    "as_impeller_multiple",
    "centroid_radius_in_diameters",
    "centroids",
    "core_layer_profile",
    "dominant_frequency",
    "exponential_mixing_constant",
    "knight_omega",
    "layer_labels",
    "mixing_rate",
    "mixing_state",
    "quadrant_labels",
    "rad_s_to_rpm",
    "random_cov_estimate",
    "rate_per_revolution",
    "rpm_to_rad_s",
    "segregated_cov",
    "turning_rate",
]
