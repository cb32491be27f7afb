"""scikit-fuzzy's Mamdani evaluation of the controller, repeated in numpy over a batch: the same
discretised output universe, the same cut points, the same piecewise-linear centroid, so it agrees
with scikit-fuzzy's `compute()` to rounding."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from robot_agent.control.fuzzy_system import FuzzyConfig, rule_consequents

FloatArray = npt.NDArray[np.float64]


class ExactSurface:
    """scikit-fuzzy's Mamdani evaluation, vectorised over a batch, on normalised inputs in [−1, 1]."""

    def __init__(self, cfg: FuzzyConfig) -> None:
        self.terms = cfg.terms
        self.width = 2.0 / (cfg.terms - 1)  # term spacing = triangle half-base, normalised
        self.peaks = np.linspace(-1.0, 1.0, cfg.terms)
        # rules grouped by consequent, for one max-reduceat per output term
        consequents = rule_consequents().ravel()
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
