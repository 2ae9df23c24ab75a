"""Hand-made scenes with known answers, for tests and figures."""

from __future__ import annotations

import numpy as np

from terrain.data import labels as L
from terrain.data.synth.roads import Road, polyline, rasterize_roads
from terrain.data.synth.world import Ground, Primitives, World


def wall_hides_side_street(wall_y_m: float = 7.0, wall_height_m: float = 3.5, street_x_m: float = 25.0) -> World:
    """A straight road along +x; a side street leaves it to the left at x = street_x_m; a continuous
    wall at y = wall_y_m (from x = -60 to 90 m) hides the side street completely from the car at the origin.
    """
    main = Road(polyline((-80.0, 0.0), 0.0, [("line", 260.0)]), half_width_m=4.0, sidewalk_m=2.0)
    side = Road(polyline((street_x_m, 0.0), np.pi / 2, [("line", 120.0)]), half_width_m=3.5, sidewalk_m=1.5)
    surface, _ = rasterize_roads([main, side], (-90.0, 190.0, -140.0, 140.0), 0.2)
    prims = Primitives()
    for x in np.arange(-60.0, 90.0, 5.0):
        prims.add_box((x + 2.5, wall_y_m + 0.15), 0.0, (2.5, 0.15), (-0.5, wall_height_m), L.BUILDING)
    ego = np.stack([np.linspace(-80.0, 180.0, 521), np.full(521, -2.0)], axis=1)
    return World(
        Ground(),
        surface,
        prims,
        ego,
        layout="wall_hides_side_street",
        info={"wall_y_m": wall_y_m, "street_x_m": street_x_m},
    )
