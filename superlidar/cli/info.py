"""`superlidar info`: what a ROS1/ROS2 bag holds.

Every point-cloud topic (PointCloud2 or Livox CustomMsg) is decoded once to count points per
sweep (min/median/max) and the invalid (NaN/inf, zero-range) points dropped; ``--topic`` limits
that to one topic. ``--json FILE`` also writes the figures as JSON (atomically).
"""

from __future__ import annotations

import argparse

from superlidar.io.info import bag_info


def add_info_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="ROS1 .bag file, ROS2 bag folder, or .mcap/.db3 file")
    parser.add_argument("--topic", default=None,
                        help="the one point-cloud topic to measure; none given: every point-cloud topic")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the results as JSON to FILE")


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


def run_info(args) -> int:
    """Show what a ROS1/ROS2 bag holds: topics, message types, counts, duration, points per sweep."""
    from superlidar.io.atomic import write_json

    info = bag_info(args.bag, args.topic)
    print(format_table(info))
    if args.json:
        write_json(args.json, info)
        print(f"\nwrote {args.json}")
    return 0
