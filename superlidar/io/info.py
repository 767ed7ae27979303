"""What a ROS1/ROS2 bag holds: topics, message types, counts, duration, points per sweep.

Every point-cloud topic (PointCloud2 or Livox CustomMsg) is decoded once to count points per
sweep (min/median/max) and the invalid (NaN/inf, zero-range) points dropped (``superlidar info``).
"""

from __future__ import annotations


import numpy as np

from superlidar.errors import InputError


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
