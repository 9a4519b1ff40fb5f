"""Build the core objects from parameter sections (plain dicts, as produced by :mod:`avc_ros.config`).

The nodes and the offline tools both go through these functions, so that a
parameter means the same thing everywhere.
"""

from __future__ import annotations

from . import estimator, harmonic
from .flatness import FlatnessController
from .harmonic import HarmonicIdentifier
from .measurement import Sensor
from .plant import DISTURBANCE_PARAMS, HarmonicDisturbance, TwoDofParameters, TwoDofPlant, VaryingDisturbance
from .trajectory import BezierTrajectory


def model_parameters(section: dict) -> TwoDofParameters:
    """Table 1 values of a section, with the damping and Coulomb friction where the section has them."""
    return TwoDofParameters(
        m1=section["m1"],
        m2=section["m2"],
        k1=section["k1"],
        k2=section["k2"],
        k1p=section["k1p"],
        k2p=section["k2p"],
        c1=section.get("c1", 0.0),
        c2=section.get("c2", 0.0),
        coulomb1=section.get("coulomb1", 0.0),
        coulomb2=section.get("coulomb2", 0.0),
    )


def _get(section: dict, key: str):
    return section.get(key, DISTURBANCE_PARAMS[key].default)


def build_disturbance(plant: dict) -> HarmonicDisturbance | VaryingDisturbance:
    """The plant's disturbance: today's :class:`HarmonicDisturbance` unless a profile or a second harmonic is set.

    The keys of :data:`~avc_ros.core.plant.DISTURBANCE_PARAMS` are optional (their defaults apply), so a
    stationary scenario builds exactly the object it always did.
    """
    a, w, ph = plant["disturbance_amplitude"], plant["disturbance_frequency"], plant["disturbance_phase"]
    profile = _get(plant, "disturbance_profile")
    a2 = _get(plant, "disturbance_second_amplitude")
    if profile == "constant" and a2 == 0.0:
        return HarmonicDisturbance(a, w, ph)
    w1 = _get(plant, "disturbance_frequency_final")
    a1 = _get(plant, "disturbance_amplitude_final")
    return VaryingDisturbance(
        a,
        w,
        ph,
        profile=profile,
        change_time=None if profile == "constant" else _get(plant, "disturbance_change_time"),
        omega_final=w if w1 < 0.0 else w1,
        amplitude_final=a if a1 < 0.0 else a1,
        second_amplitude=a2,
        second_omega=_get(plant, "disturbance_second_frequency"),
        second_phase=_get(plant, "disturbance_second_phase"),
    )


def build_plant(plant: dict, t0: float = 0.0) -> TwoDofPlant:
    return TwoDofPlant(model_parameters(plant), build_disturbance(plant), t0=t0, substeps=plant["integration_substeps"])


def build_sensor(plant: dict) -> Sensor:
    return Sensor(
        plant["sample_period"],
        counts_per_meter=plant["encoder_counts_per_meter"],
        noise_std=plant["position_noise_std"],
        grid_offset=plant.get("encoder_grid_offset", 0.0),  # (a hand-made section may lack it: 0)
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
