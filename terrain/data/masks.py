"""Target masks: cluster the BEV image of Y into regions; a point is "in a mask" when its pixel is.

The seed used Segment Anything on the BEV image. The segmenter is pluggable (`Segmenter` protocol):
- `MorphologySegmenter` (default, no weights): morphological closing joins nearby Y pixels into
  blobs, connected components number them. Every Y pixel is kept in its blob, so every Y point lies
  inside some mask by construction.
- `SamSegmenter`: Segment Anything's automatic mask generator, used only when the user has the
  `segment_anything` package and a checkpoint on disk; nothing is downloaded. Y pixels SAM leaves
  uncovered fall back to the morphology clusters, so the "every Y point in a mask" rule still holds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

import numpy as np
from scipy import ndimage


class Segmenter(Protocol):
    name: str

    def segment(self, occupancy_bev: np.ndarray) -> np.ndarray:
        """(H, W) bool image of Y -> (H, W) int32 cluster ids, 0 = in no mask."""
        ...


class MorphologySegmenter:
    """Closing with a disk of `closing_radius_px`, then 8-connected components."""

    name = "morphology"

    def __init__(self, closing_radius_px: int = 3) -> None:
        if closing_radius_px < 0:
            raise ValueError(f"closing_radius_px must be >= 0, got {closing_radius_px}")
        self.closing_radius_px = closing_radius_px

    def segment(self, occupancy_bev: np.ndarray) -> np.ndarray:
        occ = np.asarray(occupancy_bev, dtype=bool)
        r = self.closing_radius_px
        if r > 0:
            yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
            disk = (xx * xx + yy * yy) <= r * r
            # pad so the erosion step of the closing does not eat blobs touching the border
            padded = np.pad(occ, r + 1)
            closed = ndimage.binary_closing(padded, structure=disk)[r + 1 : -(r + 1), r + 1 : -(r + 1)]
            closed |= occ
        else:
            closed = occ
        labels, _ = ndimage.label(closed, structure=np.ones((3, 3), dtype=bool))
        return labels.astype(np.int32)

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "closing_radius_px": self.closing_radius_px}


class SamSegmenter:
    """Segment Anything on the BEV image, from a local checkpoint only (never downloads)."""

    name = "sam"

    def __init__(self, checkpoint: str | Path, model_type: str = "vit_b", device: str = "cpu") -> None:
        path = Path(checkpoint)
        if not path.is_file():
            raise FileNotFoundError(f"SAM checkpoint {path} does not exist; SAM weights must be on disk")
        try:
            from segment_anything import SamAutomaticMaskGenerator, sam_model_registry  # type: ignore
        except ImportError as exc:  # pragma: no cover - optional dependency
            raise ImportError("the 'sam' segmenter needs the segment_anything package installed") from exc
        sam = sam_model_registry[model_type](checkpoint=str(path)).to(device)
        self._generator = SamAutomaticMaskGenerator(sam)
        self._fallback = MorphologySegmenter()
        self.checkpoint, self.model_type = str(path), model_type

    def segment(self, occupancy_bev: np.ndarray) -> np.ndarray:
        occ = np.asarray(occupancy_bev, dtype=bool)
        image = np.repeat((occ * 255).astype(np.uint8)[:, :, None], 3, axis=2)
        out = np.zeros(occ.shape, dtype=np.int32)
        masks = sorted(self._generator.generate(image), key=lambda m: -m["area"])
        next_id = 1
        for m in masks:
            seg = m["segmentation"] & occ & (out == 0)
            if seg.any():
                out[seg] = next_id
                next_id += 1
        rest = occ & (out == 0)
        if rest.any():
            fb = self._fallback.segment(rest)
            out[rest] = fb[rest] + next_id - 1
        return out

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "checkpoint": self.checkpoint, "model_type": self.model_type}


def make_segmenter(name: str = "morphology", **options: Any) -> Segmenter:
    """Build a segmenter by name: 'morphology' (closing_radius_px) or 'sam' (checkpoint, model_type)."""
    if name == "morphology":
        return MorphologySegmenter(**options)
    if name == "sam":
        return SamSegmenter(**options)
    raise ValueError(f"unknown segmenter {name!r}; expected 'morphology' or 'sam'")
