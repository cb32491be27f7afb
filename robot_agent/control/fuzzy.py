"""The method's fuzzy path-tracking controller: built with scikit-fuzzy, evaluated by a fast equivalent form.

Inputs are the angle deviation e_θ (robot heading − path heading, positive = pointing left of the path)
and the centre deviation e_d (signed lateral offset, positive = robot left of the path); the output is
the wheel-speed difference Δ = v_right − v_left (positive turns left). Seven uniform triangular terms
cover each universe, an expert rule base maps them (AND = min, accumulation = max, Mamdani) and the
aggregate is defuzzified by its centroid, J_0 = Σ ω(J_i)·J_i / Σ ω(J_i).

scikit-fuzzy's `ControlSystemSimulation.compute()` takes milliseconds per call, so `FastFuzzyController`
evaluates the same controller in numpy: `decide_exact_batch` repeats scikit-fuzzy's arithmetic (its
discretised output universe, the cut points it inserts, its piecewise-linear centroid) and agrees with
it to rounding; `decide`/`decide_batch` interpolate a table of that exact surface. `agreement` measures
both against scikit-fuzzy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import skfuzzy.control as ctrl
from skfuzzy.membership import trimf
from tqdm import tqdm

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


def _rule_consequents() -> npt.NDArray[np.intp]:
    """(terms, terms) output term index of the rule for (angle term, centre term)."""
    index = {label: k for k, label in enumerate(TERM_LABELS)}
    return np.array([[index[label] for label in row] for row in RULE_TABLE], dtype=np.intp)


def _triangles(universe: FloatArray, terms: int) -> list[tuple[float, float, float]]:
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
        for label, abc in zip(TERM_LABELS, _triangles(var.universe, cfg.terms), strict=True):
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


class _ExactSurface:
    """scikit-fuzzy's Mamdani evaluation, vectorised over a batch, on normalised inputs in [−1, 1]."""

    def __init__(self, cfg: FuzzyConfig) -> None:
        self.terms = cfg.terms
        self.width = 2.0 / (cfg.terms - 1)  # term spacing = triangle half-base, normalised
        self.peaks = np.linspace(-1.0, 1.0, cfg.terms)
        # rules grouped by consequent, for one max-reduceat per output term
        consequents = _rule_consequents().ravel()
        self.rule_order = np.argsort(consequents, kind="stable")
        self.group_starts = np.searchsorted(consequents[self.rule_order], np.arange(cfg.terms))
        if len(np.unique(consequents)) != cfg.terms:
            raise ValueError("every output term needs at least one rule")
        # the output universe exactly as scikit-fuzzy discretises it, with each grid point's pair of
        # neighbouring terms: uniform triangles sum to one, so m_j(u) = 1 − τ and m_{j+1}(u) = τ
        self.grid = np.linspace(-1.0, 1.0, cfg.output_points)
        self.grid_term, self.grid_tau = self._pair(self.grid)
        # Σ area and Σ moment of the trapezoids over the grid are linear in the grid values: weights
        x1, step = self.grid[:-1], np.diff(self.grid)
        self.area_weights = np.zeros_like(self.grid)
        self.area_weights[:-1] += 0.5 * step
        self.area_weights[1:] += 0.5 * step
        self.moment_weights = np.zeros_like(self.grid)
        self.moment_weights[:-1] += step * (0.5 * x1 + step / 6.0)
        self.moment_weights[1:] += step * (0.5 * x1 + step / 3.0)

    def _pair(self, u: FloatArray) -> tuple[npt.NDArray[np.intp], FloatArray]:
        s = (u + 1.0) / self.width
        j = np.clip(np.floor(s).astype(np.intp), 0, self.terms - 2)
        return j, np.clip(s - j, 0.0, 1.0)

    def memberships(self, x: FloatArray) -> FloatArray:
        """(B, terms) membership degrees of normalised inputs x: (B,), clipped to the universe."""
        x = np.clip(x, -1.0, 1.0)
        return np.clip(1.0 - np.abs(x[:, None] - self.peaks) / self.width, 0.0, 1.0)

    def cuts(self, angle_norm: FloatArray, centre_norm: FloatArray) -> FloatArray:
        """(B, terms) activation of each output term: max over its rules of min(μ_θ, μ_d)."""
        firing = np.minimum(
            self.memberships(angle_norm)[:, :, None], self.memberships(centre_norm)[:, None, :]
        )
        firing = firing.reshape(len(angle_norm), -1)[:, self.rule_order]
        return np.maximum.reduceat(firing, self.group_starts, axis=1)

    def _aggregate(self, cut: FloatArray, u: FloatArray) -> FloatArray:
        """Aggregated output membership max_k min(c_k, m_k(u)) at points u: (B, P), cut: (B, terms)."""
        j, tau = self._pair(u)
        left = np.take_along_axis(cut, j, axis=1)
        right = np.take_along_axis(cut, j + 1, axis=1)
        return np.maximum(np.minimum(left, 1.0 - tau), np.minimum(right, tau))

    @staticmethod
    def _segments(
        x1: FloatArray, y1: FloatArray, x2: FloatArray, y2: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Area and first moment of the linear pieces (x1, y1)–(x2, y2), exactly as skfuzzy's centroid."""
        h = x2 - x1
        return 0.5 * h * (y1 + y2), h * (0.5 * x1 * (y1 + y2) + h * (y1 + 2.0 * y2) / 6.0)

    def centroid(self, cut: FloatArray) -> FloatArray:
        """(B,) normalised output for output-term activations cut: (B, terms)."""
        # defuzzification: J_0 = Σ ω(J_i)·J_i / Σ ω(J_i), as scikit-fuzzy does it: the piecewise-linear
        # centroid over its output grid plus the points where each term's triangle crosses its cut level.
        grid = self.grid
        on_grid = np.maximum(
            np.minimum(cut[:, self.grid_term], 1.0 - self.grid_tau),
            np.minimum(cut[:, self.grid_term + 1], self.grid_tau),
        )
        area, moment = on_grid @ self.area_weights, on_grid @ self.moment_weights

        off = self.width * (1.0 - cut)
        crossings = np.clip(np.concatenate([self.peaks - off, self.peaks + off], axis=1), -1.0, 1.0)
        crossings.sort(axis=1)
        at_crossing = self._aggregate(cut, crossings)
        cell = np.clip(np.searchsorted(grid, crossings, side="right") - 1, 0, len(grid) - 2)
        # Re-sum each grid interval that holds crossings over its sub-pieces: interval start, the
        # crossings in order, interval end. Replace the interval's plain trapezoid by them.
        first = np.ones_like(cell, dtype=bool)
        first[:, 1:] = cell[:, 1:] != cell[:, :-1]
        last = np.ones_like(cell, dtype=bool)
        last[:, :-1] = first[:, 1:]
        rows = np.arange(len(cut))[:, None]
        start_y, end_y = on_grid[rows, cell], on_grid[rows, cell + 1]
        prev_x = np.where(first, grid[cell], np.roll(crossings, 1, axis=1))
        prev_y = np.where(first, start_y, np.roll(at_crossing, 1, axis=1))
        a_cell, m_cell = self._segments(grid[cell], start_y, grid[cell + 1], end_y)
        a_in, m_in = self._segments(prev_x, prev_y, crossings, at_crossing)
        a_out, m_out = self._segments(crossings, at_crossing, grid[cell + 1], end_y)
        area += (a_in + np.where(last, a_out, 0.0) - np.where(first, a_cell, 0.0)).sum(axis=1)
        moment += (m_in + np.where(last, m_out, 0.0) - np.where(first, m_cell, 0.0)).sum(axis=1)
        # no rule fired (cannot happen with full coverage): Δ = 0
        fired = area > 0.0
        return np.where(fired, moment / np.where(fired, area, 1.0), 0.0)

    def evaluate(self, angle_norm: FloatArray, centre_norm: FloatArray, *, chunk: int = 8192) -> FloatArray:
        """(B,) normalised output for normalised inputs (B,), in chunks to bound memory."""
        out = np.empty(len(angle_norm))
        for start in range(0, len(angle_norm), chunk):
            part = slice(start, start + chunk)
            out[part] = self.centroid(self.cuts(angle_norm[part], centre_norm[part]))
        return out


@dataclass(frozen=True, slots=True)
class _Table:
    """The tabulated surface, shared by every controller with the same config (built once, read-only)."""

    mps: FloatArray  # (table_points, table_points) Δ in m/s over [−range, range]²; rows: angle
    rows: list[list[float]]  # the same as plain floats: scalar lookups without numpy
    lower: npt.NDArray[np.bool_]  # (table_points − 1,) grid cell lies in the lower half of its term cell
    lower_list: list[bool]


@functools.lru_cache(maxsize=4)
def _tabulate(cfg: FuzzyConfig) -> _Table:
    exact = _ExactSurface(cfg)
    n = cfg.table_points
    axis = np.linspace(-1.0, 1.0, n)
    half = n // 2 + 1  # the surface is odd, f(−θ, −d) = −f(θ, d): compute half the rows, mirror the rest
    angle, centre = np.meshgrid(axis[:half], axis, indexing="ij")
    rows = exact.evaluate(angle.ravel(), centre.ravel()).reshape(half, n)
    table = np.empty((n, n))
    table[:half] = rows
    table[half:] = -rows[: n - half][::-1, ::-1]
    table = 0.5 * (table - table[::-1, ::-1]) * cfg.max_diff_mps  # exactly odd, so f(0, 0) = 0
    table.flags.writeable = False
    # Each term cell (one vertex to the next, on both inputs) splits into quadrants; the crease of
    # min(μ_θ, μ_d) runs along the main diagonal in two of them and along the anti-diagonal in the others.
    half_cell = (n - 1) // (2 * (cfg.terms - 1))
    lower = (np.arange(n - 1) // half_cell) % 2 == 0
    return _Table(mps=table, rows=table.tolist(), lower=lower, lower_list=lower.tolist())


class FastFuzzyController:
    """The controller of `build_skfuzzy_controller`, fast: a tabulated form (default) and an exact one.

    `decide`/`decide_batch` interpolate the exact surface tabulated on a `table_points`² grid: linearly on
    triangles whose diagonals follow the surface's creases (the lines μ_θ = μ_d of the min), so the error
    shrinks with the square of the grid step (bilinear interpolation across the creases would only halve
    it per doubling): 0.022 % of the output range at worst over 10⁶ random inputs for the defaults.
    `decide_exact_batch` is scikit-fuzzy's arithmetic vectorised. Inputs beyond the universes are clipped
    to their edge (the tracker treats |e_θ| > 10° or |e_d| > 100 mm as off-track anyway). Outputs are
    Δ = v_right − v_left in m/s.

    The surface is odd, zero at zero, saturates at ±(1 − w/3)·max_diff_mps, and decreases in each input
    where |e_θ/range + e_d/range| ≤ 1. Beyond that band one output term saturates and max–min inference
    with a centroid ripples (its cut dips between input vertices): up to 1.5 % of the output range,
    exactly as in scikit-fuzzy.
    """

    def __init__(self, cfg: FuzzyConfig | None = None) -> None:
        self.config = cfg or FuzzyConfig()
        self._exact = _ExactSurface(self.config)
        tabulated = _tabulate(self.config)  # built once per config (about 0.5 s), then shared
        n = self.config.table_points
        self._table = tabulated.mps
        self._flat = tabulated.mps.ravel()
        self._rows = tabulated.rows
        self._lower = tabulated.lower_list
        self._lower_arr = tabulated.lower
        self._last = float(n - 1)
        self._angle_scale = 0.5 * (n - 1) / self.config.angle_range_rad  # grid cells per rad
        self._centre_scale = 0.5 * (n - 1) / self.config.centre_range_m  # grid cells per m

    @property
    def table_mps(self) -> FloatArray:
        """(table_points, table_points) read-only Δ in m/s; rows: angle, columns: centre deviation."""
        return self._table

    def decide(self, angle_dev_rad: float, centre_dev_m: float) -> float:
        """Δ = v_right − v_left in m/s for one robot (tabulated form). NaN inputs raise ValueError."""
        last = self._last
        x = (angle_dev_rad * self._angle_scale) + 0.5 * last
        y = (centre_dev_m * self._centre_scale) + 0.5 * last
        x = 0.0 if x < 0.0 else (last if x > last else x)
        y = 0.0 if y < 0.0 else (last if y > last else y)
        i = int(x)
        j = int(y)
        if i == last:
            i -= 1
        if j == last:
            j -= 1
        fx = x - i
        fy = y - j
        row0 = self._rows[i]
        row1 = self._rows[i + 1]
        v00 = row0[j]
        v01 = row0[j + 1]
        v10 = row1[j]
        v11 = row1[j + 1]
        if self._lower[i] == self._lower[j]:  # split along the main diagonal
            if fx >= fy:
                return v00 + fx * (v10 - v00) + fy * (v11 - v10)
            return v00 + fy * (v01 - v00) + fx * (v11 - v01)
        if fx + fy <= 1.0:  # split along the anti-diagonal
            return v00 + fx * (v10 - v00) + fy * (v01 - v00)
        return v11 + (1.0 - fx) * (v01 - v11) + (1.0 - fy) * (v10 - v11)

    def decide_batch(self, angle_dev_rad: npt.ArrayLike, centre_dev_m: npt.ArrayLike) -> FloatArray:
        """(B,) Δ in m/s for angle_dev_rad: (B,) and centre_dev_m: (B,) (tabulated form)."""
        a, d = self._inputs(angle_dev_rad, centre_dev_m)
        last = self._last
        x = np.clip(a * self._angle_scale + 0.5 * last, 0.0, last)
        y = np.clip(d * self._centre_scale + 0.5 * last, 0.0, last)
        i = np.minimum(x.astype(np.intp), int(last) - 1)
        j = np.minimum(y.astype(np.intp), int(last) - 1)
        fx = x - i
        fy = y - j
        n = int(last) + 1
        k = i * n + j
        flat = self._flat
        v00, v01, v10, v11 = flat[k], flat[k + 1], flat[k + n], flat[k + n + 1]
        main = self._lower_arr[i] == self._lower_arr[j]
        first = np.where(main, fx >= fy, fx + fy <= 1.0)  # which of the cell's two triangles
        # the four triangles' planes, chosen per point (the formulas of `decide`)
        main_value = np.where(
            first, v00 + fx * (v10 - v00) + fy * (v11 - v10), v00 + fy * (v01 - v00) + fx * (v11 - v01)
        )
        anti_value = np.where(
            first,
            v00 + fx * (v10 - v00) + fy * (v01 - v00),
            v11 + (1.0 - fx) * (v01 - v11) + (1.0 - fy) * (v10 - v11),
        )
        value: FloatArray = np.where(main, main_value, anti_value)
        return value

    def decide_exact_batch(self, angle_dev_rad: npt.ArrayLike, centre_dev_m: npt.ArrayLike) -> FloatArray:
        """(B,) Δ in m/s, scikit-fuzzy's arithmetic vectorised (agrees with its compute() to rounding)."""
        a, d = self._inputs(angle_dev_rad, centre_dev_m)
        cfg = self.config
        return self._exact.evaluate(a / cfg.angle_range_rad, d / cfg.centre_range_m) * cfg.max_diff_mps

    @staticmethod
    def _inputs(angle_dev_rad: npt.ArrayLike, centre_dev_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        a = np.asarray(angle_dev_rad, dtype=np.float64).ravel()
        d = np.asarray(centre_dev_m, dtype=np.float64).ravel()
        if a.shape != d.shape:
            raise ValueError(f"angle and centre deviations differ in shape: {a.shape} vs {d.shape}")
        if np.isnan(a).any() or np.isnan(d).any():
            raise ValueError("deviations must not be NaN")
        return a, d


def agreement_inputs(cfg: FuzzyConfig, n: int, seed: int = 0) -> tuple[FloatArray, FloatArray]:
    """(n + 25,) angle deviations (rad) and centre deviations (m): n uniform over the universes, then
    every pair of {−2, −1, 0, 1, 2} × range (the edges, zero, and beyond the universe)."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(-cfg.angle_range_rad, cfg.angle_range_rad, n)
    centre = rng.uniform(-cfg.centre_range_m, cfg.centre_range_m, n)
    levels = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    grid_a, grid_d = np.meshgrid(levels * cfg.angle_range_rad, levels * cfg.centre_range_m, indexing="ij")
    return np.concatenate([angle, grid_a.ravel()]), np.concatenate([centre, grid_d.ravel()])


def agreement(
    cfg: FuzzyConfig, n: int = 10_000, seed: int = 0, *, chunk: int = 500, progress: bool = False
) -> dict[str, Any]:
    """Largest |fast − scikit-fuzzy| over `agreement_inputs`, as a fraction of the output range.

    scikit-fuzzy runs `compute()` on array inputs, `chunk` at a time (its per-element arithmetic is the
    scalar one; the rule order is derived once per call instead of once per input). Returns `n`,
    `n_total`, `max_diff_frac` (tabulated form), `max_diff_frac_exact`, `mean_diff_frac`, `worst_input`.
    """
    angle, centre = agreement_inputs(cfg, n, seed)
    system = build_skfuzzy_system(cfg)
    reference = np.empty_like(angle)
    with tqdm(total=len(angle), desc="agreement vs scikit-fuzzy", unit="input", disable=not progress) as bar:
        for start in range(0, len(angle), chunk):
            part = slice(start, start + chunk)
            reference[part] = skfuzzy_decide_batch(system, cfg, angle[part], centre[part])
            bar.update(len(reference[part]))
    fast = FastFuzzyController(cfg)
    diff = np.abs(fast.decide_batch(angle, centre) - reference) / cfg.output_range_mps
    diff_exact = np.abs(fast.decide_exact_batch(angle, centre) - reference) / cfg.output_range_mps
    worst = int(np.argmax(diff))
    return {
        "n": n,
        "n_total": len(angle),
        "seed": seed,
        "max_diff_frac": float(diff.max()),
        "max_diff_frac_exact": float(diff_exact.max()),
        "mean_diff_frac": float(diff.mean()),
        "worst_input": {"angle_dev_rad": float(angle[worst]), "centre_dev_m": float(centre[worst])},
    }
