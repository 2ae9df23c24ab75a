"""`terrain-data`: synth (write synthetic sequences), targets (build the training cache), real-pairs
(training pairs from real frames with road hidden on purpose), stats (sim versus real), show (figures)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _int_list(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers like 40,44,60, got {text!r}") from exc


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="terrain-data", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="write synthetic SemanticKITTI-format sequences")
    s.add_argument("--out", required=True, type=Path, help="dataset root; writes OUT/sequences/00 ...")
    s.add_argument("--sequences", type=int, default=8, help="number of sequences (one random world each)")
    s.add_argument("--frames", type=int, default=6, help="frames per sequence")
    s.add_argument("--seed", type=int, default=0, help="dataset seed; sequence i uses seed (SEED, i)")
    s.add_argument("--start", type=int, default=0, help="index of the first sequence (to extend a dataset)")
    s.add_argument("--kinds", default=None, help="comma-separated layouts to draw from (default: all)")
    s.add_argument("--balanced", action="store_true", help="cycle through the layouts (sequence i: kind i mod K)")
    s.add_argument("--reduced-lidar", action="store_true", help="16 beams x 512 columns (fast, for tests)")
    s.add_argument(
        "--profile",
        default="default",
        choices=("default", "kitti"),
        help="world generator: default (the original worlds) or kitti (KITTI-like streets, curbs, verges, "
        "parked cars, vegetation, roughness; the measured KITTI beam table and remission)",
    )
    s.add_argument("--overwrite", action="store_true", help="regenerate sequences that already exist")

    t = sub.add_parser("targets", help="build the training sample cache (X, G, Y, masks) of a dataset")
    t.add_argument("--root", required=True, type=Path, help="dataset root holding sequences/XX")
    t.add_argument("--out", required=True, type=Path, help="cache directory")
    t.add_argument("--d-y", type=float, default=1.0, help="buffer: no target closer than this to X (m)")
    t.add_argument("--traversable", type=_int_list, default=(40, 44, 60), help="traversable ids, e.g. 40,44,60")
    t.add_argument("--segmenter", default="morphology", choices=("morphology", "sam"))
    t.add_argument("--closing-radius", type=int, default=3, help="morphology: closing radius in pixels")
    t.add_argument("--sam-checkpoint", type=Path, default=None, help="sam: local checkpoint file")
    t.add_argument("--sam-model-type", default="vit_b")
    t.add_argument("--sequences", default=None, help="comma-separated sequence names (default: all)")
    t.add_argument("--max-later-frames", type=int, default=None, help="real data: later frames aggregated into G")
    t.add_argument("--overwrite", action="store_true", help="rebuild samples that already exist")

    r = sub.add_parser("real-pairs", help="training pairs from real labelled frames with road hidden on purpose")
    r.add_argument("--root", required=True, type=Path, help="real dataset root holding sequences/XX")
    r.add_argument("--out", required=True, type=Path, help="cache directory")
    r.add_argument("--variants", type=int, default=6, help="pairs per real frame")
    r.add_argument("--seed", type=int, default=0, help="pairs of (seed, sequence, frame, variant) are reproducible")
    r.add_argument("--d-y", type=float, default=1.0, help="buffer: no target closer than this to X (m)")
    r.add_argument("--sequences", default=None, help="comma-separated sequence names (default: all)")
    r.add_argument("--max-later-frames", type=int, default=None, help="later frames aggregated into G")
    r.add_argument("--overwrite", action="store_true", help="rebuild pairs that already exist")

    st = sub.add_parser("stats", help="sim-versus-real statistics of target caches (JSON + figure)")
    st.add_argument("--cache", action="append", required=True, type=Path, help="target cache (repeatable)")
    st.add_argument("--out", type=Path, default=Path("docs/figures/sim_vs_real.png"), help="figure; JSON beside it")
    st.add_argument("--limit", type=int, default=None, help="at most this many frames per cache (evenly spread)")
    st.add_argument("--name", action="append", default=None, help="legend name of each --cache, in order")

    w = sub.add_parser("show", help="figures like the seed's Fig. 2 from a cache")
    w.add_argument("--cache", type=Path, default=None, help="cache to draw samples from")
    w.add_argument("--layouts", action="store_true", help="also draw one random world per layout kind")
    w.add_argument("--profile", default="default", choices=("default", "kitti"), help="worlds of --layouts")
    w.add_argument("--out-dir", type=Path, default=Path("docs/figures"))
    w.add_argument("--index", type=int, nargs="*", default=None, help="cache entries to draw (default: first)")
    w.add_argument("--prefix", default="data_", help="file name prefix")
    return p


def _synth(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from terrain.data.synth.lidar import LidarConfig
    from terrain.data.synth.writer import SynthConfig, generate_dataset

    kitti = args.profile == "kitti"
    if args.reduced_lidar:
        lidar = replace(LidarConfig.reduced(), intensity="kitti") if kitti else LidarConfig.reduced()
    else:
        lidar = LidarConfig.kitti() if kitti else LidarConfig()
    kinds = tuple(k for k in args.kinds.split(",") if k) if args.kinds else None
    config = SynthConfig(n_frames=args.frames, lidar=lidar, kinds=kinds, balanced=args.balanced, profile=args.profile)
    summaries = generate_dataset(
        args.out, args.sequences, args.seed, config, skip_existing=not args.overwrite, start=args.start
    )
    layouts: dict[str, int] = {}
    for s in summaries:
        layouts[s["layout"]] = layouts.get(s["layout"], 0) + 1
    print(json.dumps({"out": str(args.out), "sequences": len(summaries), "frames": args.frames, "layouts": layouts}))
    return 0


def _targets(args: argparse.Namespace) -> int:
    from terrain.data.cache import build_cache
    from terrain.data.targets import TargetConfig

    if args.segmenter == "sam":
        if args.sam_checkpoint is None:
            print("error: --segmenter sam needs --sam-checkpoint PATH (weights on disk)", file=sys.stderr)
            return 2
        options = {"checkpoint": str(args.sam_checkpoint), "model_type": args.sam_model_type}
    else:
        options = {"closing_radius_px": args.closing_radius}
    config = TargetConfig(
        d_y_m=args.d_y,
        traversable=tuple(args.traversable),
        segmenter=args.segmenter,
        segmenter_options=options,
        max_later_frames=args.max_later_frames,
    )
    seqs = [s for s in args.sequences.split(",") if s] if args.sequences else None
    m = build_cache(args.root, args.out, config, sequences=seqs, skip_existing=not args.overwrite)
    n_y = [e["n_y"] for e in m["entries"]]
    print(
        json.dumps(
            {
                "out": str(args.out),
                "entries": m["n_entries"],
                "source": m["source"],
                "mean_n_y": sum(n_y) / max(len(n_y), 1),
            }
        )
    )
    return 0


def _real_pairs(args: argparse.Namespace) -> int:
    from terrain.data.real_pairs import PairConfig, build_pairs_cache
    from terrain.data.targets import TargetConfig

    if args.variants < 1:
        print(f"error: --variants must be >= 1, got {args.variants}", file=sys.stderr)
        return 2
    seqs = [s for s in args.sequences.split(",") if s] if args.sequences else None
    m = build_pairs_cache(
        args.root,
        args.out,
        PairConfig(variants=args.variants, seed=args.seed),
        TargetConfig(d_y_m=args.d_y, max_later_frames=args.max_later_frames),
        sequences=seqs,
        skip_existing=not args.overwrite,
    )
    n_y = [e["n_y"] for e in m["entries"]]
    print(json.dumps({"out": str(args.out), "entries": m["n_entries"], "mean_n_y": sum(n_y) / max(len(n_y), 1)}))
    return 0


def _stats(args: argparse.Namespace) -> int:
    from terrain.data.stats import write_stats

    if args.name is not None and len(args.name) != len(args.cache):
        print(f"error: got {len(args.name)} --name for {len(args.cache)} --cache (one each, or none)", file=sys.stderr)
        return 2
    doc = write_stats([str(c) for c in args.cache], args.out, args.limit, args.name)
    keys = ("returns_per_scan", "road_share", "sidewalk_share", "vegetation_terrain_share", "road_width_m")
    for s in doc["caches"]:
        print(json.dumps({"cache": s["cache"], **{k: s[k] for k in keys}, "height_bands": s["height_bands"]}))
    return 0


def _show(args: argparse.Namespace) -> int:
    from terrain.data.cache import TargetCache
    from terrain.data.figures import plot_layouts, plot_sample

    if args.layouts:
        name = "synth_layouts.png" if args.profile == "default" else f"synth_{args.profile}_layouts.png"
        print(plot_layouts(args.out_dir / f"{args.prefix}{name}", profile=args.profile))
    if args.cache is None:
        if not args.layouts:
            print("error: show needs --cache CACHE and/or --layouts", file=sys.stderr)
            return 2
        return 0
    cache = TargetCache(args.cache)
    for i in args.index if args.index else [0]:
        sample = cache.load(i)
        m = sample.meta
        name = f"{args.prefix}{m.get('source', 'x')}_{m['sequence']}_{int(m['frame']):06d}.png"
        title = (
            f"{m.get('source')} sequence {m['sequence']} frame {m['frame']}: |X|={m.get('n_x')} "
            f"|G|={m.get('n_g')} |Y|={m.get('n_y')}"
        )
        print(plot_sample(sample, args.out_dir / name, title=title))
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    commands = {"synth": _synth, "targets": _targets, "real-pairs": _real_pairs, "stats": _stats, "show": _show}
    return commands[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
