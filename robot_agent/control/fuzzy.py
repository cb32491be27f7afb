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
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from tqdm import tqdm

from robot_agent.control.fuzzy_exact import ExactSurface as _ExactSurface
from robot_agent.control.fuzzy_system import (
    RULE_TABLE,
    TERM_LABELS,
    FuzzyConfig,
    build_skfuzzy_controller,
    build_skfuzzy_system,
    skfuzzy_decide,
    skfuzzy_decide_batch,
)

__all__ = [
    "RULE_TABLE",
    "TERM_LABELS",
    "FastFuzzyController",
    "FuzzyConfig",
    "_ExactSurface",
    "agreement",
    "agreement_inputs",
    "build_skfuzzy_controller",
    "build_skfuzzy_system",
    "skfuzzy_decide",
    "skfuzzy_decide_batch",
]

FloatArray = npt.NDArray[np.float64]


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
