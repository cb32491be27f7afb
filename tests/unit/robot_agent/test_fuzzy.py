"""The fuzzy controller: fast forms against scikit-fuzzy, signs and shape, and `edgefleet bench control`."""

from __future__ import annotations

import math
import types

import numpy as np
import pytest
import skfuzzy.control as ctrl

import robot_agent.control as control
from robot_agent.control.fuzzy import (
    RULE_TABLE,
    TERM_LABELS,
    FastFuzzyController,
    FuzzyConfig,
    _ExactSurface,
    agreement,
    agreement_inputs,
    build_skfuzzy_controller,
    build_skfuzzy_system,
    skfuzzy_decide,
    skfuzzy_decide_batch,
)

CFG = FuzzyConfig()
ANGLE = CFG.angle_range_rad
CENTRE = CFG.centre_range_m
PEAK_MPS = (1.0 - 1.0 / 9.0) * CFG.max_diff_mps  # centroid of a full half-triangle shoulder, (1 − w/3)·max


@pytest.fixture(scope="module")
def fast() -> FastFuzzyController:
    return FastFuzzyController(CFG)


@pytest.fixture(scope="module")
def sim() -> ctrl.ControlSystemSimulation:
    return build_skfuzzy_controller(CFG)  # building scikit-fuzzy's 49-rule graph takes a while


def test_public_api_is_all() -> None:
    public = {
        name
        for name, value in vars(control).items()
        if not name.startswith("_") and not isinstance(value, types.ModuleType)
    }
    assert public == set(control.__all__)


def test_rule_table_is_the_pd_table() -> None:
    for i, row in enumerate(RULE_TABLE):
        for j, label in enumerate(row):
            expected = min(3, max(-3, -((i - 3) + (j - 3))))
            assert label == TERM_LABELS[expected + 3], (i, j)


@pytest.mark.timeout(120)
def test_fast_forms_agree_with_skfuzzy_on_10000_random_inputs() -> None:
    result = agreement(CFG, n=10_000, seed=1)
    assert result["n_total"] >= 10_000
    assert result["max_diff_frac"] <= 1e-3  # the bound: 0.1 % of the output range
    assert result["max_diff_frac_exact"] <= 1e-12  # the exact form repeats scikit-fuzzy's arithmetic


def test_skfuzzy_array_compute_equals_its_scalar_compute(sim: ctrl.ControlSystemSimulation) -> None:
    # `agreement` feeds scikit-fuzzy arrays (one rule-order derivation per call); it must be the same
    # controller as the per-decision compute(): edges, zero, beyond the universe, and random inputs.
    angle, centre = agreement_inputs(CFG, 25, seed=2)
    scalar = np.array([skfuzzy_decide(sim, CFG, a, d) for a, d in zip(angle, centre, strict=True)])
    array = skfuzzy_decide_batch(build_skfuzzy_system(CFG), CFG, angle, centre)
    np.testing.assert_array_equal(array, scalar)


def test_tabulated_form_stays_close_to_the_exact_surface(fast: FastFuzzyController) -> None:
    rng = np.random.default_rng(3)
    angle = rng.uniform(-ANGLE, ANGLE, 100_000)
    centre = rng.uniform(-CENTRE, CENTRE, 100_000)
    error = np.abs(fast.decide_batch(angle, centre) - fast.decide_exact_batch(angle, centre))
    assert error.max() / CFG.output_range_mps <= 2.5e-4


def test_single_decision_equals_the_batch(fast: FastFuzzyController) -> None:
    angle, centre = agreement_inputs(CFG, 2000, seed=4)
    single = [fast.decide(a, d) for a, d in zip(angle.tolist(), centre.tolist(), strict=True)]
    np.testing.assert_allclose(single, fast.decide_batch(angle, centre), rtol=0, atol=1e-12)
    assert isinstance(single[0], float)


def test_zero_at_zero(fast: FastFuzzyController) -> None:
    assert fast.decide(0.0, 0.0) == 0.0
    assert fast.decide_batch([0.0], [0.0])[0] == 0.0
    assert abs(fast.decide_exact_batch([0.0], [0.0])[0]) < 1e-12


def test_odd_symmetry(fast: FastFuzzyController) -> None:
    angle, centre = agreement_inputs(CFG, 5000, seed=5)
    for f in (fast.decide_batch, fast.decide_exact_batch):
        np.testing.assert_allclose(f(-angle, -centre), -f(angle, centre), rtol=0, atol=1e-12)
    for a, d in zip(angle[:200].tolist(), centre[:200].tolist(), strict=True):
        assert fast.decide(-a, -d) == pytest.approx(-fast.decide(a, d), abs=1e-12)


@pytest.mark.parametrize(
    ("angle_dev_rad", "centre_dev_m"),
    [(0.0, 0.02), (0.0, CENTRE), (0.05, 0.0), (ANGLE, 0.0), (0.02, 0.03), (0.1, -0.02), (-0.01, 0.06)],
)
def test_left_of_path_or_pointing_left_turns_right(
    fast: FastFuzzyController, sim: ctrl.ControlSystemSimulation, angle_dev_rad: float, centre_dev_m: float
) -> None:
    # the sign conventions the tracker relies on: positive deviations (left) → Δ = v_r − v_l < 0
    assert skfuzzy_decide(sim, CFG, angle_dev_rad, centre_dev_m) < 0.0
    assert fast.decide(angle_dev_rad, centre_dev_m) < 0.0
    assert fast.decide(-angle_dev_rad, -centre_dev_m) > 0.0


def test_non_increasing_in_each_input_where_the_rules_are_unsaturated(fast: FastFuzzyController) -> None:
    table = fast.table_mps
    axis = np.linspace(-1.0, 1.0, CFG.table_points)
    a, d = np.meshgrid(axis, axis, indexing="ij")
    central = np.abs(a + d) <= 1.0  # i_θ + i_d within the table's unclamped band
    step_angle = np.diff(table, axis=0)
    step_centre = np.diff(table, axis=1)
    assert step_angle[central[1:] & central[:-1]].max() <= 1e-12
    assert step_centre[central[:, 1:] & central[:, :-1]].max() <= 1e-12
    # along both axes through zero it is strictly decreasing
    middle = CFG.table_points // 2
    assert np.diff(table[:, middle]).max() < 0.0
    assert np.diff(table[middle, :]).max() < 0.0


def _largest_rise(values: np.ndarray) -> float:
    """max over i < j of values[j] − values[i]."""
    return float((values - np.minimum.accumulate(values)).max())


def test_saturated_corners_ripple_slightly_as_skfuzzy_does(fast: FastFuzzyController) -> None:
    # Max–min inference with a centroid is not monotone where one output term saturates: its cut dips
    # between input vertices and the clipped shoulder's centroid moves. The ripple is the method's,
    # scikit-fuzzy shows the same one; it stays below 2 % of the output range.
    table = fast.table_mps
    rises = [_largest_rise(column) for column in table.T]
    assert max(rises) / CFG.output_range_mps < 0.02
    worst = int(np.argmax(rises))
    centre_m = (-1.0 + 2.0 * worst / (CFG.table_points - 1)) * CENTRE
    angle = np.linspace(-ANGLE, ANGLE, CFG.table_points)
    reference = skfuzzy_decide_batch(build_skfuzzy_system(CFG), CFG, angle, np.full_like(angle, centre_m))
    assert _largest_rise(reference) == pytest.approx(max(rises), rel=1e-6)


def test_saturation_at_the_edges(fast: FastFuzzyController, sim: ctrl.ControlSystemSimulation) -> None:
    assert fast.decide(ANGLE, CENTRE) == pytest.approx(-PEAK_MPS, abs=1e-12)
    assert fast.decide(-ANGLE, -CENTRE) == pytest.approx(PEAK_MPS, abs=1e-12)
    # a saturated rule table: pointing fully left is enough, wherever the robot is on the left half
    assert fast.decide(ANGLE, 0.0) == pytest.approx(-PEAK_MPS, abs=1e-12)
    # beyond the universe the inputs are clipped to its edge
    assert fast.decide(3 * ANGLE, 5 * CENTRE) == fast.decide(ANGLE, CENTRE)
    assert fast.decide(-math.inf, 0.0) == fast.decide(-ANGLE, 0.0)
    np.testing.assert_array_equal(
        fast.decide_batch([2 * ANGLE, -2 * ANGLE], [0.5 * CENTRE, 9.0]),
        fast.decide_batch([ANGLE, -ANGLE], [0.5 * CENTRE, CENTRE]),
    )
    # the corners are the extremes of the whole surface
    assert fast.table_mps.max() == pytest.approx(PEAK_MPS, abs=1e-12)
    assert fast.table_mps.min() == pytest.approx(-PEAK_MPS, abs=1e-12)
    assert skfuzzy_decide(sim, CFG, ANGLE, CENTRE) == pytest.approx(-PEAK_MPS, abs=1e-9)


def test_no_rule_fired_gives_zero() -> None:
    # cannot happen with the full rule base, but the centroid of an empty aggregate must not be NaN
    np.testing.assert_array_equal(_ExactSurface(CFG).centroid(np.zeros((2, CFG.terms))), [0.0, 0.0])


def test_bad_inputs_and_configs_are_refused(fast: FastFuzzyController) -> None:
    with pytest.raises(ValueError):
        fast.decide(math.nan, 0.0)
    with pytest.raises(ValueError):
        fast.decide_batch([0.0, math.nan], [0.0, 0.0])
    with pytest.raises(ValueError):
        fast.decide_batch([0.0, 0.1], [0.0])
    with pytest.raises(ValueError, match="7 terms"):
        FuzzyConfig(terms=5)
    with pytest.raises(ValueError, match="output_points"):
        FuzzyConfig(output_points=201)  # triangle peaks at ±1/3, ±2/3 would fall between grid points
    with pytest.raises(ValueError, match="table_points"):
        FuzzyConfig(table_points=401)
    with pytest.raises(ValueError, match="max_diff_mps"):
        FuzzyConfig(max_diff_mps=0.0)
