"""SemanticKITTI semantic ids (raw, as stored in `.label` files) and their colours.

Which ids count as traversable is configuration (`DEFAULT_TRAVERSABLE`); everything that decides
"is this road?" takes a `traversable` tuple so real and synthetic data use one definition.
"""

from __future__ import annotations

import numpy as np

UNLABELED = 0
CAR = 10
TRUCK = 18
PERSON = 30
ROAD = 40
PARKING = 44
SIDEWALK = 48
OTHER_GROUND = 49
BUILDING = 50
FENCE = 51
LANE_MARKING = 60
VEGETATION = 70
TRUNK = 71
TERRAIN = 72
POLE = 80
TRAFFIC_SIGN = 81

DEFAULT_TRAVERSABLE: tuple[int, ...] = (ROAD, PARKING, LANE_MARKING)

LABEL_NAMES: dict[int, str] = {
    UNLABELED: "unlabeled",
    CAR: "car",
    TRUCK: "truck",
    PERSON: "person",
    ROAD: "road",
    PARKING: "parking",
    SIDEWALK: "sidewalk",
    OTHER_GROUND: "other-ground",
    BUILDING: "building",
    FENCE: "fence",
    LANE_MARKING: "lane-marking",
    VEGETATION: "vegetation",
    TRUNK: "trunk",
    TERRAIN: "terrain",
    POLE: "pole",
    TRAFFIC_SIGN: "traffic-sign",
}

# RGB in [0, 255], SemanticKITTI's colour map (semantic-kitti.yaml, converted from BGR).
LABEL_COLORS: dict[int, tuple[int, int, int]] = {
    UNLABELED: (0, 0, 0),
    CAR: (100, 150, 245),
    TRUCK: (80, 30, 180),
    PERSON: (255, 30, 30),
    ROAD: (255, 0, 255),
    PARKING: (255, 150, 255),
    SIDEWALK: (75, 0, 75),
    OTHER_GROUND: (175, 0, 75),
    BUILDING: (255, 200, 0),
    FENCE: (255, 120, 50),
    LANE_MARKING: (150, 255, 170),
    VEGETATION: (0, 175, 0),
    TRUNK: (135, 60, 0),
    TERRAIN: (150, 240, 80),
    POLE: (255, 240, 150),
    TRAFFIC_SIGN: (255, 0, 0),
}


def is_traversable(semantic: np.ndarray, traversable: tuple[int, ...] = DEFAULT_TRAVERSABLE) -> np.ndarray:
    """Bool array: which semantic ids (any shape) are in `traversable`."""
    return np.isin(semantic, np.asarray(traversable, dtype=semantic.dtype if semantic.size else np.int64))


def label_colors(semantic: np.ndarray) -> np.ndarray:
    """(N,) semantic ids -> (N, 3) float colours in [0, 1]; unknown ids are grey."""
    lut = np.full((1 << 16, 3), 128, dtype=np.uint8)
    for k, rgb in LABEL_COLORS.items():
        lut[k] = rgb
    return lut[np.asarray(semantic, dtype=np.int64) & 0xFFFF].astype(np.float32) / 255.0
