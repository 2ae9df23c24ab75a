"""Training samples: the target cache, preprocessed once per frame, as fixed-size tensors.

`terrain.data.cache.TargetCache` holds raw scans and targets. Running `terrain_spec.preprocess`
(ROI crop + FPS, ~20-35 ms per 124k-point scan) on every step would dominate training, so the
network inputs of all frames are computed once and stored in a file keyed by the PreprocessSpec
(and the cache's identity): change the spec and a new file is built, never a stale one reused.

Every item has a fixed shape, so the default collate works:
    points   (n_points, 3) float32  network input (sensor frame, metres)
    y_xyz    (n_targets, 3) float32 targets Y resampled to n_targets (random per item)
    y_valid  () bool                False when the frame has no hidden road (Y empty)
    mask_bev (256, 256) bool        pixels inside any target mask (Eq. 2)
    y_near_bev (256, 256, 3) float32 per BEV pixel, the nearest target column (x, y, z): the loss's
                                    O(M) prediction -> target lookup over all of Y
    y_cells  (32, 32) bool          coarse BEV cells (1.6 m) holding a target: the anchor-score target
    index    () int64               frame index in the cache

Augmentation (training only): the mirror y -> -y with probability 1/2. The ROI and the BEV grid are
symmetric in y, so the mirrored frame is another valid frame (BEV column j -> 255 - j).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from terrain.data.cache import TargetCache
from terrain_spec.grid import BEV_PIXEL_M, BEV_SHAPE, VOLUME_MIN_M, bev_pixels
from terrain_spec.preprocess import PreprocessError, PreprocessSpec, preprocess

BEV = BEV_SHAPE[0]
PREPROCESSED_FORMAT = 1


def target_cells(y_xyz: np.ndarray, grid: int = 32) -> np.ndarray:
    """(grid, grid) bool: coarse BEV cells (256 / grid pixels a side) holding at least one target."""
    occ = np.zeros((BEV, BEV), dtype=bool)
    if len(y_xyz):
        i, j, ok = bev_pixels(y_xyz)
        occ[i[ok], j[ok]] = True
    f = BEV // grid
    return np.asarray(occ.reshape(grid, f, grid, f).any(axis=(1, 3)), dtype=bool)


def nearest_target_table(y_xyz: np.ndarray) -> np.ndarray:
    """(256, 256, 3) float32: for every BEV pixel, the nearest target column's centre (x, y) and mean z.

    One Euclidean distance transform of the targets' BEV footprint (scipy, ~3 ms). Targets outside
    the grid are ignored; no targets -> zeros (the loss skips such samples).
    """
    from scipy import ndimage

    table = np.zeros((BEV, BEV, 3), dtype=np.float32)
    if len(y_xyz) == 0:
        return table
    i, j, ok = bev_pixels(y_xyz)
    if not ok.any():
        return table
    flat = i[ok] * BEV + j[ok]
    count = np.bincount(flat, minlength=BEV * BEV)
    z_mean = np.bincount(flat, weights=y_xyz[ok, 2], minlength=BEV * BEV) / np.maximum(count, 1)
    occupied = (count > 0).reshape(BEV, BEV)
    ii, jj = ndimage.distance_transform_edt(~occupied, return_distances=False, return_indices=True)
    table[..., 0] = VOLUME_MIN_M[0] + (ii + 0.5) * BEV_PIXEL_M
    table[..., 1] = VOLUME_MIN_M[1] + (jj + 0.5) * BEV_PIXEL_M
    table[..., 2] = z_mean.reshape(BEV, BEV)[ii, jj]
    return table


def preprocessed_key(cache: TargetCache, spec: PreprocessSpec) -> str:
    """Hash of the PreprocessSpec and the cache's entries: the name of the preprocessed file."""
    ident = {
        "format": PREPROCESSED_FORMAT,
        "spec": spec.to_dict(),
        "cache": str(cache.root.resolve()),
        "created": cache.manifest.get("created_utc"),
        "entries": [e["path"] for e in cache.entries],
    }
    return hashlib.sha256(json.dumps(ident, sort_keys=True).encode()).hexdigest()[:16]


def build_preprocessed(cache: TargetCache, spec: PreprocessSpec, out_path: Path, progress: bool = True) -> None:
    """Preprocess every frame of `cache` once and save inputs, targets and masks to `out_path` (.npz)."""
    from tqdm import tqdm

    points, y_list, g_list, masks, g_bevs, keep = [], [], [], [], [], []
    for i in tqdm(range(len(cache)), desc=f"preprocess {cache.root.name}", unit="frame", disable=not progress):
        s = cache.load(i)
        try:
            pts = preprocess(s.scan_xyzi, spec).network_input  # (n_points, 3 | 4)
        except PreprocessError:
            continue  # too few points in the ROI: the service would refuse this scan too
        points.append(pts)
        y_list.append(np.asarray(s.y_xyz, dtype=np.float32).reshape(-1, 3))
        g_list.append(np.asarray(s.g_xyz, dtype=np.float32).reshape(-1, 3))
        masks.append(np.packbits(np.asarray(s.mask_bev) != 0))
        g_bevs.append(np.packbits(np.asarray(s.g_bev, dtype=bool)))
        keep.append(i)
    if not keep:
        raise ValueError(f"{cache.root}: no frame has >= {spec.min_points} points in the ROI")
    y_len = np.array([len(y) for y in y_list], dtype=np.int64)
    g_len = np.array([len(g) for g in g_list], dtype=np.int64)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f"{out_path.name}.{os.getpid()}.tmp.npz")  # ranks may build it at once
    np.savez(
        tmp,
        points=np.stack(points).astype(np.float32),
        y_flat=np.concatenate(y_list).astype(np.float32).reshape(-1, 3),
        y_offsets=np.concatenate([[0], np.cumsum(y_len)]),
        g_flat=np.concatenate(g_list).astype(np.float32).reshape(-1, 3),
        g_offsets=np.concatenate([[0], np.cumsum(g_len)]),
        mask_bits=np.stack(masks),
        g_bev_bits=np.stack(g_bevs),
        cache_index=np.asarray(keep, dtype=np.int64),
        spec_json=np.array(json.dumps(spec.to_dict())),
    )
    tmp.replace(out_path)


class TerrainDataset(Dataset):
    """Fixed-size training items from a target cache (see the module docstring for the fields)."""

    def __init__(
        self,
        cache_root: str | Path,
        spec: PreprocessSpec,
        n_targets: int = 2048,
        augment: bool = False,
        preprocessed_dir: str | Path | None = None,
        seed: int = 0,
        progress: bool = True,
        sequences: list[str] | None = None,
        exclude_sequences: list[str] | None = None,
        anchor_grid: int = 32,
        intensity_dropout: float = 0.0,
    ) -> None:
        if not 0.0 <= intensity_dropout <= 1.0:
            raise ValueError(f"intensity_dropout must be a probability in [0, 1], got {intensity_dropout}")
        self.intensity_dropout = intensity_dropout
        self.cache = TargetCache(cache_root)
        self.spec = spec
        self.n_targets = n_targets
        self.augment = augment
        self.anchor_grid = anchor_grid
        self.seed = seed
        self.epoch = 0
        pre_dir = Path(preprocessed_dir) if preprocessed_dir else self.cache.root.parent / "preprocessed"
        self.preprocessed_path = pre_dir / f"{self.cache.root.name}-{preprocessed_key(self.cache, spec)}.npz"
        if not self.preprocessed_path.is_file():
            build_preprocessed(self.cache, spec, self.preprocessed_path, progress)
        with np.load(self.preprocessed_path, allow_pickle=False) as z:
            self.points = z["points"]  # (F, n_points, 3 | 4): x, y, z[, relative intensity]
            self.y_flat = z["y_flat"]
            self.y_offsets = z["y_offsets"]
            self.g_flat = z["g_flat"]
            self.g_offsets = z["g_offsets"]
            self.mask_bits = z["mask_bits"]
            self.g_bev_bits = z["g_bev_bits"]
            self.cache_index = z["cache_index"]
        if self.points.shape[1:] != (spec.n_points, spec.n_inputs):
            raise ValueError(
                f"{self.preprocessed_path}: inputs {self.points.shape}, expected (F, {spec.n_points}, {spec.n_inputs})"
            )
        seqs = [str(self.cache.entries[int(c)].get("sequence", "")) for c in self.cache_index]
        keep = [
            r
            for r, sq in enumerate(seqs)
            if (sequences is None or sq in sequences) and (exclude_sequences is None or sq not in exclude_sequences)
        ]
        if not keep:
            raise ValueError(
                f"{self.cache.root}: no frame left after the sequence filter {sequences=} {exclude_sequences=}"
            )
        self.rows = np.asarray(keep, dtype=np.int64)  # dataset index -> row of the preprocessed arrays

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def sequences(self) -> list[str]:
        """Sorted names of the sequences in this dataset."""
        return sorted({str(self.meta(i).get("sequence", "")) for i in range(len(self))})

    def set_epoch(self, epoch: int) -> None:
        """Reseed the per-item randomness (target subsample, mirror) for a new epoch, reproducibly."""
        self.epoch = epoch

    def targets(self, i: int) -> np.ndarray:
        """All targets Y of item i, (Ny, 3) float32 (no augmentation)."""
        r = self.rows[i]
        return self.y_flat[self.y_offsets[r] : self.y_offsets[r + 1]]

    def ground_truth(self, i: int) -> np.ndarray:
        """All traversable voxel centroids G of item i, (Ng, 3) float32 (no augmentation)."""
        r = self.rows[i]
        return self.g_flat[self.g_offsets[r] : self.g_offsets[r + 1]]

    def mask(self, i: int) -> np.ndarray:
        return np.unpackbits(self.mask_bits[self.rows[i]])[: BEV * BEV].reshape(BEV, BEV).astype(bool)

    def g_bev(self, i: int) -> np.ndarray:
        return np.unpackbits(self.g_bev_bits[self.rows[i]])[: BEV * BEV].reshape(BEV, BEV).astype(bool)

    def meta(self, i: int) -> dict[str, Any]:
        return dict(self.cache.entries[int(self.cache_index[self.rows[i]])])

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng((self.seed, self.epoch, int(i)))
        points = self.points[self.rows[i]].copy()
        y = self.targets(i)
        y_valid = len(y) > 0
        table = nearest_target_table(y)
        cells = target_cells(y, self.anchor_grid)
        if y_valid:
            pick = rng.choice(len(y), self.n_targets, replace=len(y) < self.n_targets)
            y = y[pick].copy()
        else:
            y = np.zeros((self.n_targets, 3), dtype=np.float32)
        mask = self.mask(i)
        if self.augment and rng.random() < 0.5:
            points[:, 1] *= -1.0
            y[:, 1] *= -1.0
            mask = mask[:, ::-1].copy()
            table = table[:, ::-1].copy()
            table[..., 1] *= -1.0
            cells = cells[:, ::-1].copy()
        # drawn only when on, so that every other recipe's items stay what they were
        drop = self.augment and self.intensity_dropout > 0 and points.shape[1] == 4
        if drop and rng.random() < self.intensity_dropout:
            points[:, 3] = 1.0  # "no intensities": what an x, y, z scan is fed (PreprocessSpec.missing_intensity)
        return {
            "points": torch.from_numpy(points),
            "y_xyz": torch.from_numpy(y),
            "y_valid": torch.tensor(y_valid),
            "mask_bev": torch.from_numpy(mask),
            "y_near_bev": torch.from_numpy(table),
            "y_cells": torch.from_numpy(cells),
            "index": torch.tensor(int(i)),
        }


def parse_cache_spec(spec: str) -> tuple[str, list[str] | None, int]:
    """'PATH[:seq=00,01][:repeat=N]' -> (path, sequences or None, repeat >= 1).

    How an extra training cache is named on the command line: `cache/real:seq=00,01,02,03:repeat=5`
    trains on those four real sequences, each frame counted 5 times per epoch (oversampling a small
    set beside a large one)."""
    path, *opts = spec.split(":")
    sequences: list[str] | None = None
    repeat = 1
    for opt in opts:
        key, sep, value = opt.partition("=")
        if key == "seq" and sep and value:
            sequences = [s for s in value.split(",") if s]
        elif key == "repeat" and sep and value.isdigit() and int(value) >= 1:
            repeat = int(value)
        else:
            raise ValueError(
                f"bad training cache option {opt!r} in {spec!r}: expected PATH[:seq=SEQ,SEQ...][:repeat=N], N >= 1"
            )
    if not path:
        raise ValueError(f"training cache spec {spec!r} has no path: expected PATH[:seq=SEQ,SEQ...][:repeat=N]")
    return path, sequences, repeat


class MixedDataset(Dataset):
    """Several TerrainDatasets as one, each repeated `repeat` times per epoch (same item fields)."""

    def __init__(self, parts: list[tuple[TerrainDataset, int]]) -> None:
        if not parts:
            raise ValueError("MixedDataset needs at least one dataset")
        self.parts = parts
        self.index: list[tuple[int, int]] = [
            (p, i) for p, (ds, repeat) in enumerate(parts) for _ in range(repeat) for i in range(len(ds))
        ]

    def __len__(self) -> int:
        return len(self.index)

    def set_epoch(self, epoch: int) -> None:
        for ds, _ in self.parts:
            ds.set_epoch(epoch)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        p, j = self.index[i]
        return self.parts[p][0][j]
