"""The annealer's tuning, on its own so that the planner and the annealing loop read the same knobs
without importing each other."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SAConfig:
    """Tuning of the annealer. Lengths in cells are multiplied by the map resolution."""

    chains: int = 4
    # graph searches giving the chains' initial paths: `anyangle` (corner lattice, tautened) tracks the
    # any-angle optimum and its homotopy class; A* adds a second, different start
    initial: tuple[str, ...] = ("anyangle", "astar")
    iterations: int = 300  # when the budget sets none
    points: int = 0  # M; 0 = per problem from its initial path's length and `spacing_cells`
    spacing_cells: float = 2.0  # target distance between path points
    min_points: int = 12  # size classes: 12, 24, 48, 96
    max_points: int = 96
    delta: float = 0.05  # δ of F = δ·F_l + (1 − δ)·F_z
    step: float = 0.1  # initial preconditioned gradient step (1 = jump to the minimiser of F_l)
    max_move_cells: float = 1.0  # cap of the gradient step per point and iteration
    trust_sigmoids: float = 2.0  # ... and at most this many sigmoid temperatures
    noise_gain: float = 0.3  # Langevin noise relative to the temperature's own scale
    accept_t_start: float = 0.02  # Metropolis temperature, cooled geometrically (F_l/ℓ² ~ M − 1)
    accept_t_end: float = 1e-4
    sigmoid_t_start_cells: float = 0.5  # hidden-neuron temperature, cooled geometrically
    sigmoid_t_end_cells: float = 0.01
    margin_cells: float = 0.05  # extra inflation of the energy's obstacles beyond the robot radius
    quench_fraction: float = 0.1  # the last iterations run without noise
    subsamples: int = 2  # penalty samples inside each segment, besides its end points
    sigmoid_levels: int = 20
    bucket_cells: float = 1.0
    reach_cells: float = 2.0
    # skip the (point, obstacle) pairs whose penalty is provably at most this at the current sigmoid
    # temperature (penalty.py); None evaluates every pair within reach
    cutoff_z: float | None = 2e-4
    pair_bucket_cells: float = 0.25  # the grid the pairs are binned on
    dtype: str = "float32"
