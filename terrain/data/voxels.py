"""The SemanticKITTI scene-completion voxel grid and its bit-packed file formats.

Grid: 256 x 256 x 32 voxels of 0.2 m over x in [0, 51.2), y in [-25.6, 25.6), z in [-2, 4.4) of the
scan's sensor frame; C order [x, y, z]. Voxel (i, j, k) has centroid
(0.2 i + 0.1, -25.6 + 0.2 j + 0.1, -2.0 + 0.2 k + 0.1).

Files in `voxels/`: `.bin`, `.invalid`, `.occluded` hold one bit per voxel, packed most-significant bit
first (the first voxel of the C-order flattening is bit 7 of byte 0); `.label` holds one uint16 (LE) per
voxel with the raw SemanticKITTI id.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrain_spec.grid import GRID_SHAPE, VOLUME_MAX_M, VOLUME_MIN_M, VOXEL_M

# the names the data code uses for the grid of terrain_spec.grid (defined there only)
VOXEL_SIZE_M = VOXEL_M
GRID_MIN_M = VOLUME_MIN_M
GRID_MAX_M = VOLUME_MAX_M
N_VOXELS = GRID_SHAPE[0] * GRID_SHAPE[1] * GRID_SHAPE[2]
PACKED_BYTES = N_VOXELS // 8
LABEL_BYTES = N_VOXELS * 2


class VoxelFormatError(ValueError):
    """A voxel file has the wrong size (truncated, or not a 256 x 256 x 32 grid)."""


def pack_bits(occupancy: np.ndarray) -> np.ndarray:
    """(256, 256, 32) bool grid -> (262144,) uint8, first voxel (C order) in the most significant bit."""
    occ = np.asarray(occupancy)
    if occ.shape != GRID_SHAPE:
        raise VoxelFormatError(f"expected a {GRID_SHAPE} grid, got shape {occ.shape}")
    return np.packbits(occ.reshape(-1).astype(bool), bitorder="big")


def unpack_bits(packed: np.ndarray) -> np.ndarray:
    """(262144,) uint8 -> (256, 256, 32) bool grid; inverse of `pack_bits`."""
    buf = np.asarray(packed, dtype=np.uint8).reshape(-1)
    if buf.size != PACKED_BYTES:
        raise VoxelFormatError(f"expected {PACKED_BYTES} packed bytes, got {buf.size}")
    return np.unpackbits(buf, bitorder="big").astype(bool).reshape(GRID_SHAPE)


def _read_exact(path: Path, expected_bytes: int) -> bytes:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"voxel file {path} does not exist (expected {expected_bytes} bytes)")
    data = path.read_bytes()
    if len(data) != expected_bytes:
        raise VoxelFormatError(f"voxel file {path} is {len(data)} bytes, expected {expected_bytes} bytes")
    return data


def read_voxel_bits(path: str | Path) -> np.ndarray:
    """Read a `.bin` / `.invalid` / `.occluded` file -> (256, 256, 32) bool."""
    return unpack_bits(np.frombuffer(_read_exact(Path(path), PACKED_BYTES), dtype=np.uint8))


def write_voxel_bits(path: str | Path, occupancy: np.ndarray) -> None:
    Path(path).write_bytes(pack_bits(occupancy).tobytes())


def read_voxel_labels(path: str | Path) -> np.ndarray:
    """Read a voxel `.label` file -> (256, 256, 32) uint16 raw semantic ids."""
    data = _read_exact(Path(path), LABEL_BYTES)
    return np.frombuffer(data, dtype="<u2").astype(np.uint16).reshape(GRID_SHAPE)


def write_voxel_labels(path: str | Path, labels: np.ndarray) -> None:
    lab = np.asarray(labels)
    if lab.shape != GRID_SHAPE:
        raise VoxelFormatError(f"expected a {GRID_SHAPE} label grid, got shape {lab.shape}")
    Path(path).write_bytes(np.ascontiguousarray(lab, dtype="<u2").tobytes())


def voxel_indices(points_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) sensor-frame points -> ((N, 3) int64 voxel indices, (N,) bool inside the grid)."""
    pts = np.asarray(points_xyz, dtype=np.float64)[:, :3]
    ijk = np.floor((pts - np.asarray(GRID_MIN_M)) / VOXEL_SIZE_M).astype(np.int64)
    inside = np.all((ijk >= 0) & (ijk < np.asarray(GRID_SHAPE)), axis=1)
    return ijk, inside


def voxel_centroids(ijk: np.ndarray) -> np.ndarray:
    """(N, 3) integer voxel indices -> (N, 3) float32 centroids in metres."""
    return (np.asarray(GRID_MIN_M) + VOXEL_SIZE_M * (np.asarray(ijk, dtype=np.float64) + 0.5)).astype(np.float32)


def occupancy_from_points(points_xyz: np.ndarray) -> np.ndarray:
    """(256, 256, 32) bool grid of the voxels holding at least one of the points."""
    ijk, inside = voxel_indices(points_xyz)
    grid = np.zeros(GRID_SHAPE, dtype=bool)
    ijk = ijk[inside]
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    return grid
