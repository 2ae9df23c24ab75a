"""Figures like the seed paper's Fig. 2: (a) ground-truth road G over the scan coloured by label,
(b) the target Y after removing what the scan covers (d_y buffer), with its masks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrain.data.cache import TargetSample
from terrain.data.labels import label_colors
from terrain.data.voxels import GRID_MAX_M, GRID_MIN_M


def plot_sample(sample: TargetSample, path: str | Path, title: str | None = None, dpi: int = 110) -> Path:
    """Write a two-panel PNG of one cached sample; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    xyz = sample.scan_xyzi[:, :3]
    keep = (xyz[:, 0] >= GRID_MIN_M[0] - 10) & (xyz[:, 0] < GRID_MAX_M[0] + 10) & (np.abs(xyz[:, 1]) < 36)
    extent = (GRID_MIN_M[1], GRID_MAX_M[1], GRID_MIN_M[0], GRID_MAX_M[0])  # plotted as (y -> left, x -> up)
    fig, axes = plt.subplots(1, 2, figsize=(12, 6.4), constrained_layout=True)
    ax = axes[0]
    ax.scatter(-sample.g_xyz[:, 1], sample.g_xyz[:, 0], s=1.0, c="k", marker="s", linewidths=0, label="G (road voxels)")
    ax.scatter(-xyz[keep, 1], xyz[keep, 0], s=0.3, c=label_colors(sample.scan_label[keep]), linewidths=0)
    ax.set_title("(a) ground-truth road G (black) over the scan (label colours)")
    ax = axes[1]
    masks = sample.mask_bev
    n = int(masks.max())
    if n:
        rng = np.random.default_rng(0)
        cmap = ListedColormap(np.vstack([[1, 1, 1, 0], np.c_[rng.uniform(0.3, 0.95, (n, 3)), np.full(n, 0.6)]]))
        ax.imshow(
            np.flipud(masks)[:, ::-1],
            cmap=cmap,
            vmin=0,
            vmax=n,
            extent=(-extent[1], -extent[0], extent[2], extent[3]),
            interpolation="nearest",
        )
    ax.scatter(-sample.x_xyz[:, 1], sample.x_xyz[:, 0], s=0.3, c="0.7", linewidths=0, label="X (scan road)")
    ax.scatter(-sample.y_xyz[:, 1], sample.y_xyz[:, 0], s=0.15, c="k", linewidths=0, label="Y = G \\ X")
    d_y = sample.meta.get("d_y_m", "?")
    ax.set_title(f"(b) target Y (black, d_y = {d_y} m) and its {n} masks (colours)")
    ax.legend(loc="lower left", markerscale=8, fontsize=8)
    for ax in axes:
        ax.set_xlim(-36, 36)
        ax.set_ylim(-5, 56)
        ax.set_aspect("equal")
        ax.set_xlabel("-y (m, right)")
        ax.set_ylabel("x (m, forward)")
        ax.add_patch(plt.Rectangle((-25.6, 0), 51.2, 51.2, fill=False, ls="--", lw=0.8, color="0.4"))
    if title:
        fig.suptitle(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_layouts(path: str | Path, seed: int = 0, dpi: int = 80, profile: str = "default") -> Path:
    """One random world per layout kind: ground labels, occluder footprints and the first frame's scan
    (`profile` "kitti": the KITTI-like worlds and sensor)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from terrain.data.synth.layout import KINDS, LEAD_IN_M, random_world
    from terrain.data.synth.layout_kitti import random_world_kitti
    from terrain.data.synth.lidar import LidarConfig
    from terrain.data.synth.raycast import scan_world

    if profile not in ("default", "kitti"):
        raise ValueError(f"profile must be 'default' or 'kitti', got {profile!r}")
    lidar = LidarConfig.kitti() if profile == "kitti" else LidarConfig()
    make_world = random_world_kitti if profile == "kitti" else random_world
    fig, axes = plt.subplots(2, len(KINDS), figsize=(3.2 * len(KINDS), 6.6), constrained_layout=True)
    for col, kind in enumerate(KINDS):
        rng = np.random.default_rng([seed, col])
        world = make_world(rng, travel_m=10.0, kind=kind)
        pose = world.ego_pose(LEAD_IN_M, lidar.mount_height_m)
        scan = scan_world(world, pose, lidar, rng)
        lab = world.surface.labels
        ext = (
            world.surface.x0,
            world.surface.x0 + lab.shape[0] * world.surface.res_m,
            world.surface.y0,
            world.surface.y0 + lab.shape[1] * world.surface.res_m,
        )
        img = label_colors(lab.reshape(-1)).reshape(*lab.shape, 3)
        ax = axes[0, col]
        ax.imshow(np.flipud(img)[:, ::-1], extent=(-ext[3], -ext[2], ext[0], ext[1]), interpolation="nearest")
        for i in range(world.prims.n_boxes):
            c = world.prims.box_corners(i)
            ax.fill(-c[:, 1], c[:, 0], color="0.15", alpha=0.8, lw=0)
        ax.set_title(kind)
        pts_w = scan.xyzi[:, :3] @ pose[:3, :3].T + pose[:3, 3]
        axes[1, col].scatter(-pts_w[:, 1], pts_w[:, 0], s=0.05, c=label_colors(scan.label), linewidths=0)
        for ax in axes[:, col]:
            ax.set_xlim(-40, 40)
            ax.set_ylim(-10, 70)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
    axes[0, 0].set_ylabel("world: labels + occluders")
    axes[1, 0].set_ylabel("first frame's scan")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
