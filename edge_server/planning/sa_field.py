"""The annealer's obstacle field per world: the base map's network built once, a map version's discovered
obstacles in a small network of their own beside it.

The fleet's map changes by discovered obstacles (`PlanningWorld.with_obstacles`): each fused map version
is a new world on the same grid. Building the penalty network of the whole map again for each version
(its half-plane tables and the bucket pairs of every bucket of the map) cost 0.4–0.6 s on
warehouse-large, outside the annealing's time budget. The energy is a sum over obstacles (Σ_k Z^k), so
the base map's field and the discovered obstacles' field are evaluated apart and summed: the same
penalty, the same gradient, a point is inside where it is inside either. The discovered obstacles'
field covers only their bounding box grown by the reach (a point beyond that lies beyond the reach of
every one of them, and its bucket clamps to the border, which gives the same near-zero values).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from edge_server.planning.penalty import ObstacleField
from edge_server.planning.sa_config import SAConfig
from edge_server.planning.world import PlanningWorld
from shared.geometry import ConvexPolygon

KEPT_BASES = 2  # base maps whose field is kept (a fleet plans on one; a test may alternate two)


class FieldSum:
    """Two obstacle fields evaluated as one: penalties and gradients summed, inside where either is."""

    def __init__(self, base: ObstacleField, extra: ObstacleField) -> None:
        self.base, self.extra = base, extra
        self.count = base.count + extra.count

    def evaluate(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool = True, slack_m: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        z0, g0, in0 = self.base.evaluate(points, temperature_m, with_grad=with_grad, slack_m=slack_m)
        z1, g1, in1 = self.extra.evaluate(points, temperature_m, with_grad=with_grad, slack_m=slack_m)
        grad = g0 + g1 if g0 is not None and g1 is not None else None
        return z0 + z1, grad, in0 | in1

    def evaluate_xy(
        self, x: torch.Tensor, y: torch.Tensor, temperature_m: float, *, slack_m: float = 0.0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        z0, gx0, gy0, in0 = self.base.evaluate_xy(x, y, temperature_m, slack_m=slack_m)
        z1, gx1, gy1, in1 = self.extra.evaluate_xy(x, y, temperature_m, slack_m=slack_m)
        return z0 + z1, gx0 + gx1, gy0 + gy1, in0 | in1

    def penalty(
        self, points: torch.Tensor, temperature_m: float, *, with_grad: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        z, g, _ = self.evaluate(points, temperature_m, with_grad=with_grad)
        return z, g

    def inside_any(self, points: torch.Tensor, *, slack_m: float = 0.0) -> torch.Tensor:
        return self.base.inside_any(points, slack_m=slack_m) | self.extra.inside_any(points, slack_m=slack_m)


Field = ObstacleField | FieldSum


class FieldCache:
    """`SAConfig`'s obstacle field of a world: per base map and radius, the field of the map's own
    obstacles (the last `KEPT_BASES`); per world (the last one), its discovered obstacles' field beside it."""

    def __init__(self, config: SAConfig) -> None:
        self.config = config
        self._bases: list[tuple[tuple[int, float], PlanningWorld, ObstacleField]] = []
        self._last: tuple[PlanningWorld, Field] | None = None

    def field(self, world: PlanningWorld) -> Field:
        if self._last is not None and self._last[0] is world:
            return self._last[1]
        base = world.base
        if base is None or not world.extra_obstacles or base.robot_radius_m != world.robot_radius_m:
            out: Field = self._build(world, world.convex_obstacles(**self._inflation(world)), world.bounds)
        else:
            extra = self._build(world, self._extra_polygons(world), None)
            out = FieldSum(self._base_field(base), extra)
        self._last = (world, out)
        return out

    def _base_field(self, base: PlanningWorld) -> ObstacleField:
        key = (id(base), base.robot_radius_m)
        for k, seen, f in self._bases:
            if k == key and seen is base:
                return f
        f = self._build(base, base.convex_obstacles(**self._inflation(base)), base.bounds)
        self._bases = [*self._bases[-(KEPT_BASES - 1) :], (key, base, f)]
        return f

    def _inflation(self, world: PlanningWorld) -> dict[str, float]:
        # radius 0: the cells' rectangles grown by the margin stay rectangles (4 hidden neurons each);
        # a radius rounds the corners, approximated by one chamfer per corner (8 neurons)
        step = math.pi / 2 if world.robot_radius_m == 0 else math.pi / 4
        inflate = world.robot_radius_m + self.config.margin_cells * world.resolution_m
        return {"inflate_m": inflate, "corner_step_rad": step}

    def _extra_polygons(self, world: PlanningWorld) -> list[ConvexPolygon]:
        """The world's discovered obstacles as `PlanningWorld.convex_obstacles` inflates them."""
        inflation = self._inflation(world)
        polys = [ob if isinstance(ob, ConvexPolygon) else ob.as_polygon(16) for ob in world.extra_obstacles]
        if inflation["inflate_m"] > 0:
            polys = [
                p.inflated(inflation["inflate_m"], max_corner_step_rad=inflation["corner_step_rad"])
                for p in polys
            ]
        return polys

    def _build(
        self,
        world: PlanningWorld,
        polygons: list[ConvexPolygon],
        bounds: tuple[float, float, float, float] | None,
    ) -> ObstacleField:
        cfg, res = self.config, world.resolution_m
        reach = cfg.reach_cells * res + world.robot_radius_m
        if bounds is None:  # the polygons' bounding box grown by the reach
            v = np.concatenate([p.vertices for p in polygons])
            lo, hi = v.min(0) - reach, v.max(0) + reach
            bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        return ObstacleField(
            polygons,
            bounds,
            bucket_m=cfg.bucket_cells * res,
            reach_m=reach,
            dtype=getattr(torch, cfg.dtype),
            cutoff_z=cfg.cutoff_z,
            pair_bucket_m=cfg.pair_bucket_cells * res,
        )


__all__ = ["FieldCache", "FieldSum"]
