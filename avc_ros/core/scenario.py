"""Build the core objects from parameter sections (plain dicts, as produced by :mod:`avc_ros.config`).

The nodes and the offline tools both go through these functions, so that a
parameter means the same thing everywhere.
"""

from __future__ import annotations

from . import estimator, harmonic
from .flatness import FlatnessController
from .harmonic import HarmonicIdentifier
from .measurement import Sensor
from .plant import HarmonicDisturbance, TwoDofParameters, TwoDofPlant
from .trajectory import BezierTrajectory


def model_parameters(section: dict) -> TwoDofParameters:
    """Table 1 values of a section (the plant's section may also carry damping)."""
    return TwoDofParameters(
        m1=section["m1"],
        m2=section["m2"],
        k1=section["k1"],
        k2=section["k2"],
        k1p=section["k1p"],
        k2p=section["k2p"],
        c1=section.get("c1", 0.0),
        c2=section.get("c2", 0.0),
    )


def build_disturbance(plant: dict) -> HarmonicDisturbance:
    return HarmonicDisturbance(
        plant["disturbance_amplitude"], plant["disturbance_frequency"], plant["disturbance_phase"]
    )


def build_plant(plant: dict, t0: float = 0.0) -> TwoDofPlant:
    return TwoDofPlant(model_parameters(plant), build_disturbance(plant), t0=t0, substeps=plant["integration_substeps"])


def build_sensor(plant: dict) -> Sensor:
    return Sensor(
        plant["sample_period"],
        counts_per_meter=plant["encoder_counts_per_meter"],
        noise_std=plant["position_noise_std"],
        velocity_from_positions=plant["velocity_from_positions"],
        velocity_filter_cutoff=plant["velocity_filter_cutoff"],
        seed=plant["noise_seed"],
    )


def build_identifier(identifier: dict, sample_period: float) -> HarmonicIdentifier:
    """The chapter's identifier (the ``algebraic`` method's core) from an identifier section."""
    return harmonic.identifier_from_params(model_parameters(identifier), sample_period, identifier)


def build_estimator(identifier: dict, sample_period: float) -> estimator.Estimator:
    """The estimator the identifier section's ``method`` selects, with that section's parameters."""
    return estimator.load(identifier["method"], model_parameters(identifier), sample_period, identifier)


def build_controller(controller: dict) -> FlatnessController:
    return FlatnessController(
        model_parameters(controller),
        zeta=controller["zeta"],
        omega_n=controller["omega_n"],
        force_limit=controller["force_limit"],
        form=controller["form"],
    )


def build_trajectory(controller: dict) -> BezierTrajectory:
    return BezierTrajectory(
        controller["reference_position"], controller["reference_start"], controller["reference_end"]
    )
