"""The fuzzy controller's definition: its universes (`FuzzyConfig`), the expert rule base, and the
scikit-fuzzy system built from them, with the reference evaluations that call scikit-fuzzy itself.

Inputs are the angle deviation e_θ (degrees for scikit-fuzzy) and the centre deviation e_d (mm); the
output is the wheel-speed difference normalised to [-1, 1]. Seven uniform triangular terms cover each
universe; AND = min, accumulation = max (Mamdani), centroid defuzzification.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import skfuzzy.control as ctrl
from skfuzzy.membership import trimf

FloatArray = npt.NDArray[np.float64]

TERM_LABELS: tuple[str, ...] = ("NB", "NM", "NS", "Z", "PS", "PM", "PB")
ANGLE_INPUT = "angle_dev_deg"  # scikit-fuzzy works in the method's units: degrees ...
CENTRE_INPUT = "centre_dev_mm"  # ... and millimetres
OUTPUT = "wheel_diff_norm"  # Δ / max_diff_mps, in [-1, 1]

# The expert rule base: the classic Mamdani tracking table, PD-like. Rows are the angle-deviation term,
# columns the centre-deviation term, entries the output term; output index = clamp(−(i_θ + i_d), −3, 3)
# with NB..PB = −3..3. Left of the path and/or pointing left (positive inputs) → negative Δ (turn right).
RULE_TABLE: tuple[tuple[str, ...], ...] = (
    # centre:  NB    NM    NS    Z     PS    PM    PB
    ("PB", "PB", "PB", "PB", "PM", "PS", "Z"),  # angle NB
    ("PB", "PB", "PB", "PM", "PS", "Z", "NS"),  # angle NM
    ("PB", "PB", "PM", "PS", "Z", "NS", "NM"),  # angle NS
    ("PB", "PM", "PS", "Z", "NS", "NM", "NB"),  # angle Z
    ("PM", "PS", "Z", "NS", "NM", "NB", "NB"),  # angle PS
    ("PS", "Z", "NS", "NM", "NB", "NB", "NB"),  # angle PM
    ("Z", "NS", "NM", "NB", "NB", "NB", "NB"),  # angle PB
)


@dataclass(frozen=True, slots=True)
class FuzzyConfig:
    """The controller's universes and resolutions.

    Grid sizes are chosen so that every triangle vertex (and, for the table, every half-way line between
    vertices) is a grid point: `(points − 1)` must be a multiple of `terms − 1` (of `2·(terms − 1)` for
    the table). Then scikit-fuzzy's sampled triangles are the exact triangles. With half-triangle
    shoulders the largest output is |Δ| = (1 − w/3)·max_diff_mps (w = one term spacing, 1/3 here),
    0.889 m/s for the defaults.
    """

    angle_range_rad: float = math.radians(10.0)  # universe [−range, range] of e_θ
    centre_range_m: float = 0.100  # universe [−range, range] of e_d
    terms: int = 7  # NB NM NS Z PS PM PB on each universe
    input_points: int = 601  # discretisation of the scikit-fuzzy input universes
    output_points: int = 241  # discretisation of the normalised output universe [−1, 1]
    table_points: int = 421  # per axis, for the tabulated form
    max_diff_mps: float = 1.0  # output scale: Δ = max_diff_mps × normalised output (ω = Δ / axle length)

    def __post_init__(self) -> None:
        if self.terms != len(RULE_TABLE):
            raise ValueError(f"the expert rule base is written for {len(RULE_TABLE)} terms, not {self.terms}")
        for name in ("angle_range_rad", "centre_range_m", "max_diff_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {value}")
        spacing = self.terms - 1
        for name, multiple in (("input_points", spacing), ("output_points", spacing)):
            points = getattr(self, name)
            if points < 2 or (points - 1) % multiple:
                raise ValueError(f"{name} − 1 must be a positive multiple of {multiple}, got {points}")
        if self.table_points < 2 or (self.table_points - 1) % (2 * spacing):
            raise ValueError(f"table_points − 1 must be a positive multiple of {2 * spacing}")

    @property
    def output_range_mps(self) -> float:
        """Width of the output universe, 2 × max_diff_mps: the reference for agreement fractions."""
        return 2.0 * self.max_diff_mps


def rule_consequents() -> npt.NDArray[np.intp]:
    """(terms, terms) output term index of the rule for (angle term, centre term)."""
    index = {label: k for k, label in enumerate(TERM_LABELS)}
    return np.array([[index[label] for label in row] for row in RULE_TABLE], dtype=np.intp)


def triangles(universe: FloatArray, terms: int) -> list[tuple[float, float, float]]:
    """trimf vertices [a, b, c] of the uniform terms, taken from the grid so they are exact grid points."""
    step = (len(universe) - 1) // (terms - 1)
    nodes = universe[::step]
    last = terms - 1
    return [
        (float(nodes[max(k - 1, 0)]), float(nodes[k]), float(nodes[min(k + 1, last)])) for k in range(terms)
    ]


def build_skfuzzy_system(cfg: FuzzyConfig) -> ctrl.ControlSystem:
    """The controller as a scikit-fuzzy ControlSystem (inputs in degrees and mm, output normalised)."""
    angle_deg = math.degrees(cfg.angle_range_rad)
    centre_mm = cfg.centre_range_m * 1000.0
    angle = ctrl.Antecedent(np.linspace(-angle_deg, angle_deg, cfg.input_points), ANGLE_INPUT)
    centre = ctrl.Antecedent(np.linspace(-centre_mm, centre_mm, cfg.input_points), CENTRE_INPUT)
    out = ctrl.Consequent(np.linspace(-1.0, 1.0, cfg.output_points), OUTPUT, defuzzify_method="centroid")
    for var in (angle, centre, out):
        for label, abc in zip(TERM_LABELS, triangles(var.universe, cfg.terms), strict=True):
            var[label] = trimf(var.universe, abc)
    rules = [
        ctrl.Rule(
            angle[angle_label] & centre[centre_label],
            out[RULE_TABLE[i][j]],
            label=f"{angle_label}&{centre_label}",
            and_func=np.fmin,
        )
        for i, angle_label in enumerate(TERM_LABELS)
        for j, centre_label in enumerate(TERM_LABELS)
    ]
    return ctrl.ControlSystem(rules)


def build_skfuzzy_controller(cfg: FuzzyConfig) -> ctrl.ControlSystemSimulation:
    """A scikit-fuzzy simulation of the controller; feed it with `skfuzzy_decide`."""
    return ctrl.ControlSystemSimulation(build_skfuzzy_system(cfg))


def skfuzzy_decide(
    sim: ctrl.ControlSystemSimulation, cfg: FuzzyConfig, angle_dev_rad: float, centre_dev_m: float
) -> float:
    """Δ in m/s from one scikit-fuzzy `compute()` (milliseconds per call)."""
    sim.input[ANGLE_INPUT] = math.degrees(angle_dev_rad)
    sim.input[CENTRE_INPUT] = centre_dev_m * 1000.0
    sim.compute()
    # `lenient` scikit-fuzzy leaves the output out when no rule fires: Δ = 0 then.
    return float(sim.output.get(OUTPUT, 0.0)) * cfg.max_diff_mps


def skfuzzy_decide_batch(
    system: ctrl.ControlSystem, cfg: FuzzyConfig, angle_dev_rad: npt.ArrayLike, centre_dev_m: npt.ArrayLike
) -> FloatArray:
    """(B,) Δ in m/s from one scikit-fuzzy `compute()` on array inputs (same arithmetic, per element)."""
    sim = ctrl.ControlSystemSimulation(system)  # a fresh one: array shapes may not change on a simulation
    sim.input[ANGLE_INPUT] = np.degrees(np.asarray(angle_dev_rad, dtype=np.float64))
    sim.input[CENTRE_INPUT] = np.asarray(centre_dev_m, dtype=np.float64) * 1000.0
    sim.compute()
    return np.asarray(sim.output[OUTPUT], dtype=np.float64) * cfg.max_diff_mps
