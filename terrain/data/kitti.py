"""SemanticKITTI reader and writer for the on-disk layout `sequences/XX/...` (real and synthetic).

Formats (all little-endian):
- `velodyne/NNNNNN.bin`: float32 rows (x, y, z, remission), metres, sensor frame.
- `labels/NNNNNN.label`: uint32 per point; semantic = low 16 bits, instance = high 16 bits.
- `poses.txt`: one row-major 3x4 matrix per line, the pose of each frame in the camera frame of frame 0.
- `calib.txt`: `KEY: 12 floats` lines; `Tr` maps velodyne -> camera. Velodyne pose = inv(Tr) P Tr.
- `times.txt`: one float (seconds) per frame.
- `voxels/NNNNNN.{bin,invalid,occluded,label}`: see `terrain.data.voxels`.
Truncated or missing files raise errors that name the file, its size and the expected size.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from terrain.data import voxels as vox


class DataFormatError(ValueError):
    """A dataset file is missing pieces, truncated, or does not match its companion files."""


# --- point files -------------------------------------------------------------------------------------


def read_scan(path: str | Path) -> np.ndarray:
    """`velodyne/NNNNNN.bin` -> (N, 4) float32 (x, y, z, remission)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"scan file {path} does not exist")
    data = path.read_bytes()
    if len(data) % 16:
        raise DataFormatError(
            f"scan file {path} is {len(data)} bytes, expected a multiple of 16 (4 float32 per point); "
            f"truncated? nearest whole sizes {len(data) // 16 * 16} or {(len(data) // 16 + 1) * 16} bytes"
        )
    return np.frombuffer(data, dtype="<f4").astype(np.float32).reshape(-1, 4)


def write_scan(path: str | Path, scan_xyzi: np.ndarray) -> None:
    arr = np.asarray(scan_xyzi)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise DataFormatError(f"expected an (N, 4) scan, got shape {arr.shape}")
    Path(path).write_bytes(np.ascontiguousarray(arr, dtype="<f4").tobytes())


def read_label_file(path: str | Path, n_points: int | None = None) -> np.ndarray:
    """`labels/NNNNNN.label` -> (N,) uint32 raw labels; checks N against the scan's `n_points`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"label file {path} does not exist")
    data = path.read_bytes()
    if len(data) % 4 or (n_points is not None and len(data) != 4 * n_points):
        expected = (
            f"{4 * n_points} bytes (4 per point of a {n_points}-point scan)"
            if n_points is not None
            else ("a multiple of 4 bytes")
        )
        raise DataFormatError(f"label file {path} is {len(data)} bytes, expected {expected}")
    return np.frombuffer(data, dtype="<u4").astype(np.uint32)


def split_labels(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) uint32 -> ((N,) uint16 semantic = low 16 bits, (N,) uint16 instance = high 16 bits)."""
    raw = np.asarray(raw, dtype=np.uint32)
    return (raw & 0xFFFF).astype(np.uint16), (raw >> 16).astype(np.uint16)


def write_label_file(path: str | Path, semantic: np.ndarray, instance: np.ndarray | None = None) -> None:
    sem = np.asarray(semantic, dtype=np.uint32) & 0xFFFF
    inst = np.zeros_like(sem) if instance is None else np.asarray(instance, dtype=np.uint32) & 0xFFFF
    Path(path).write_bytes(np.ascontiguousarray((inst << 16) | sem, dtype="<u4").tobytes())


# --- text files --------------------------------------------------------------------------------------


def _read_rows(path: Path, n_cols: int) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"{path} does not exist")
    rows = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        vals = line.split()
        if len(vals) != n_cols:
            raise DataFormatError(f"{path} line {lineno}: expected {n_cols} numbers, got {len(vals)}")
        rows.append([float(v) for v in vals])
    return np.asarray(rows, dtype=np.float64).reshape(-1, n_cols)


def read_poses(path: str | Path) -> np.ndarray:
    """`poses.txt` -> (F, 4, 4) float64 camera-frame poses."""
    rows = _read_rows(Path(path), 12)
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def write_poses(path: str | Path, poses: np.ndarray) -> None:
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    Path(path).write_text("".join(" ".join(f"{v:.12e}" for v in m[:3, :4].reshape(-1)) + "\n" for m in p))


def read_calib(path: str | Path) -> dict[str, np.ndarray]:
    """`calib.txt` -> {key: (4, 4) float64} (3x4 rows padded with [0, 0, 0, 1]); needs a `Tr` entry."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"calib file {path} does not exist")
    calib: dict[str, np.ndarray] = {}
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, rest = line.partition(":")
        vals = rest.split()
        if not sep or len(vals) != 12:
            raise DataFormatError(f"{path} line {lineno}: expected 'KEY: 12 numbers', got {line[:60]!r}")
        m = np.eye(4)
        m[:3, :4] = np.asarray([float(v) for v in vals]).reshape(3, 4)
        calib[key.strip()] = m
    if "Tr" not in calib:
        raise DataFormatError(f"{path} has no 'Tr:' line (velodyne -> camera); keys found: {sorted(calib)}")
    return calib


def write_calib(path: str | Path, calib: dict[str, np.ndarray]) -> None:
    lines = [f"{k}: " + " ".join(f"{v:.12e}" for v in np.asarray(m)[:3, :4].reshape(-1)) for k, m in calib.items()]
    Path(path).write_text("\n".join(lines) + "\n")


def read_times(path: str | Path) -> np.ndarray:
    """`times.txt` -> (F,) float64 seconds."""
    return _read_rows(Path(path), 1)[:, 0]


def write_times(path: str | Path, times_s: np.ndarray) -> None:
    Path(path).write_text("".join(f"{t:.6e}\n" for t in np.asarray(times_s, dtype=np.float64)))


def velodyne_poses(camera_poses: np.ndarray, tr: np.ndarray) -> np.ndarray:
    """(F, 4, 4) camera poses P and velodyne->camera `tr` -> (F, 4, 4) velodyne poses inv(Tr) P Tr.

    The result maps points of frame f's velodyne frame into frame 0's velodyne frame.
    """
    return np.linalg.inv(tr) @ camera_poses @ tr


# --- sequences ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VoxelFrame:
    """The voxel files of one frame; `label` is None where the `.label` file is absent (mini data)."""

    bin: np.ndarray  # (256, 256, 32) bool, occupied by this scan
    invalid: np.ndarray  # (256, 256, 32) bool
    occluded: np.ndarray  # (256, 256, 32) bool
    label: np.ndarray | None  # (256, 256, 32) uint16 raw semantic ids


class SemanticKittiSequence:
    """One `sequences/XX` folder. Frames are the `velodyne/*.bin` files; everything is read lazily."""

    def __init__(self, root: str | Path, sequence: str) -> None:
        self.root = Path(root)
        self.sequence = sequence
        self.path = self.root / "sequences" / sequence
        vel = self.path / "velodyne"
        if not vel.is_dir():
            raise FileNotFoundError(f"{vel} does not exist (expected a SemanticKITTI sequence folder)")
        self.frames: list[int] = sorted(int(p.stem) for p in vel.glob("*.bin"))
        self._poses: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.frames)

    def __repr__(self) -> str:
        return f"SemanticKittiSequence({str(self.root)!r}, {self.sequence!r}, frames={len(self.frames)})"

    def scan(self, frame: int) -> np.ndarray:
        return read_scan(self.path / "velodyne" / f"{frame:06d}.bin")

    def labels(self, frame: int, n_points: int | None = None) -> np.ndarray:
        """(N,) uint16 semantic ids of `frame` (instance ids dropped)."""
        if n_points is None:
            n_points = (self.path / "velodyne" / f"{frame:06d}.bin").stat().st_size // 16
        return split_labels(read_label_file(self.path / "labels" / f"{frame:06d}.label", n_points))[0]

    def has_labels(self, frame: int) -> bool:
        return (self.path / "labels" / f"{frame:06d}.label").is_file()

    def velodyne_poses(self) -> np.ndarray:
        """(F_file, 4, 4) poses of all frames listed in poses.txt, velodyne frame -> frame 0 velodyne frame."""
        if self._poses is None:
            cam = read_poses(self.path / "poses.txt")
            tr = read_calib(self.path / "calib.txt")["Tr"]
            if cam.shape[0] < (max(self.frames) + 1 if self.frames else 0):
                raise DataFormatError(
                    f"{self.path / 'poses.txt'} has {cam.shape[0]} poses, expected at least "
                    f"{max(self.frames) + 1} (one per velodyne frame)"
                )
            self._poses = velodyne_poses(cam, tr)
        return self._poses

    def pose(self, frame: int) -> np.ndarray:
        return self.velodyne_poses()[frame]

    def times(self) -> np.ndarray:
        return read_times(self.path / "times.txt")

    def has_voxels(self, frame: int) -> bool:
        return (self.path / "voxels" / f"{frame:06d}.bin").is_file()

    def has_voxel_labels(self, frame: int) -> bool:
        return (self.path / "voxels" / f"{frame:06d}.label").is_file()

    def voxels(self, frame: int) -> VoxelFrame:
        base = self.path / "voxels" / f"{frame:06d}"
        label_path = base.with_suffix(".label")
        return VoxelFrame(
            bin=vox.read_voxel_bits(base.with_suffix(".bin")),
            invalid=vox.read_voxel_bits(base.with_suffix(".invalid")),
            occluded=vox.read_voxel_bits(base.with_suffix(".occluded")),
            label=vox.read_voxel_labels(label_path) if label_path.is_file() else None,
        )

    def voxel_labels(self, frame: int) -> np.ndarray | None:
        path = self.path / "voxels" / f"{frame:06d}.label"
        return vox.read_voxel_labels(path) if path.is_file() else None


class SemanticKittiDataset:
    """A dataset root holding `sequences/XX/`; `sequences` lists the folder names in order."""

    def __init__(self, root: str | Path, sequences: list[str] | None = None) -> None:
        self.root = Path(root)
        seq_dir = self.root / "sequences"
        if not seq_dir.is_dir():
            raise FileNotFoundError(f"{seq_dir} does not exist (expected DATASET_ROOT/sequences/XX/velodyne)")
        found = sorted(
            (p.name for p in seq_dir.iterdir() if (p / "velodyne").is_dir()),
            key=lambda n: (0, int(n), n) if n.isdigit() else (1, 0, n),  # "9" < "10" < "100"
        )
        self.sequences = [s for s in found if sequences is None or s in sequences]

    def sequence(self, name: str) -> SemanticKittiSequence:
        return SemanticKittiSequence(self.root, name)

    def frames(self) -> list[tuple[str, int]]:
        """All (sequence, frame) pairs in order."""
        return [(s, f) for s in self.sequences for f in self.sequence(s).frames]
