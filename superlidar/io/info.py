"""Show what a ROS1/ROS2 bag holds: topics, message types, counts, duration, points per sweep.

Every point-cloud topic (PointCloud2 or Livox CustomMsg) is decoded once to count points per
sweep (min/median/max) and the invalid (NaN/inf, zero-range) points dropped; ``--topic`` limits
that to one topic. ``--json FILE`` also writes the figures as JSON (atomically).
"""

from __future__ import annotations

import argparse

import numpy as np

from superlidar.errors import InputError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="ROS1 .bag file, ROS2 bag folder, or .mcap/.db3 file")
    parser.add_argument("--topic", default=None,
                        help="the one point-cloud topic to measure; none given: every point-cloud topic")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the results as JSON to FILE")


def sweep_stats(bag, topic: str) -> dict:
    """Points per sweep and dropped points of one point-cloud topic (decodes every message)."""
    from tqdm import tqdm

    from superlidar.io.bags import read_scans

    counts, dropped, stamps, spans = [], 0, [], []
    for scan in tqdm(read_scans(bag, topic), desc=f"reading {topic}", unit="sweep",
                     disable=None, leave=False):
        counts.append(len(scan))
        dropped += scan.dropped
        stamps.append(scan.stamp)
        if len(scan):
            spans.append(float(scan.time.max() - scan.time.min()))
    c = np.asarray(counts, dtype=np.int64)
    gaps = np.diff(np.asarray(stamps))
    return {
        "sweeps": int(len(c)),
        "points_per_sweep": ({"min": int(c.min()), "median": float(np.median(c)),
                              "max": int(c.max())} if len(c) else None),
        "points_total": int(c.sum()),
        "dropped": int(dropped),
        "sweep_span_s_median": float(np.median(spans)) if spans else None,
        "rate_hz": float(1.0 / np.median(gaps)) if len(gaps) and np.median(gaps) > 0 else None,
    }


def bag_info(bag, topic: str | None = None) -> dict:
    """Everything ``superlidar info`` shows, as a dict."""
    from superlidar.io.bags import bag_summary, point_cloud_topic
    from superlidar.io.msgs import POINT_CLOUD_TYPES

    info = bag_summary(bag)
    clouds = [t["topic"] for t in info["topics"] if t["type"] in POINT_CLOUD_TYPES]
    if topic is not None:
        clouds = [point_cloud_topic(bag, topic)]  # InputError listing the topics if unknown
    if not clouds:
        listing = ", ".join(f"{t['topic']} ({t['type']})" for t in info["topics"]) or "none"
        raise InputError(f"{bag} has no point-cloud topic; its topics: {listing}")
    types = {t["topic"]: t["type"] for t in info["topics"]}
    info["point_clouds"] = {name: {"type": types[name], **sweep_stats(bag, name)}
                            for name in clouds}
    return info


def format_table(info: dict) -> str:
    """The human-readable report."""
    rows = [("topic", "type", "messages")] + [(t["topic"], t["type"], str(t["count"]))
                                              for t in info["topics"]]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [f"bag:       {info['path']} (ROS{info['ros']})",
             f"duration:  {info['duration_s']:.3f} s"
             + (f"  (start {info['start']:.6f}, end {info['end']:.6f})"
                if info["start"] is not None else ""),
             ""]
    lines += [f"  {a:<{w[0]}}  {b:<{w[1]}}  {c:>{w[2]}}" for a, b, c in rows]
    for name, pc in info["point_clouds"].items():
        lines.append("")
        lines.append(f"{name}: {pc['sweeps']} sweeps, {pc['points_total']} points, "
                     f"{pc['dropped']} dropped (NaN/inf or zero range)")
        if pc["points_per_sweep"]:
            p = pc["points_per_sweep"]
            lines.append(f"  points per sweep: min {p['min']}, median {p['median']:g}, "
                         f"max {p['max']}")
        if pc["sweep_span_s_median"] is not None:
            lines.append(f"  per-point time span per sweep (median): "
                         f"{pc['sweep_span_s_median'] * 1e3:.2f} ms")
        if pc["rate_hz"] is not None:
            lines.append(f"  sweep rate: {pc['rate_hz']:.2f} Hz")
    return "\n".join(lines)


def run(args) -> int:
    from superlidar.io.atomic import write_json

    info = bag_info(args.bag, args.topic)
    print(format_table(info))
    if args.json:
        write_json(args.json, info)
        print(f"\nwrote {args.json}")
    return 0
