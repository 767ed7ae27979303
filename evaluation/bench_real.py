"""Leave-points-out test on real Livox frames: project each frame, hide a seeded share of the
pixels that hold a return, densify the rest, and score the methods on the hidden pixels only
(their true intensity is known; no dense ground truth exists for these frames).

Frames (in ``--real DIR``, default the checkout's ``../shared/data/real``): the Livox Detection
CSV frame, the G3Reg Livox pair (two PCDs) and the CatchmentSci Mid-40 LAZ block. These sensors
look forward with a narrower field of view than the MID-360, so each cloud is first pitched up
(a rigid rotation about y) until its 1st-percentile elevation sits 1 deg above the image's lower
edge; then it is projected with the MID-360 panorama (or front virtual camera) used in training.
Only the masked protocol applies (the hidden pixels); SSIM is not defined on scattered pixels.
"""

from __future__ import annotations

from pathlib import Path

REAL_FILES = ("livox_detection_frame/test_data.csv", "g3reg_livox_horizon_pair/source.pcd",
              "g3reg_livox_horizon_pair/target.pcd", "catchmentsci_mid40/test.laz")


def pitch_up(xyz, lowest_deg: float, margin_deg: float = 1.0):
    """Rotate points about y so that their 1st-percentile elevation is ``lowest_deg + margin``;
    returns (points, pitch in degrees). Never pitches down."""
    import numpy as np

    elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    a = max(0.0, lowest_deg + margin_deg - float(np.percentile(elev, 1)))
    t = np.radians(a)
    c, s = np.cos(t), np.sin(t)
    R = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # x forward tilts toward +z
    return (xyz @ R.T).astype(np.float32), a


def project_real(path: Path, mode: str, max_range: float):
    """(intensity [0,1], depth m, pitch deg, returns) of one real file in the training geometry."""
    import numpy as np

    from superlidar.errors import InputError
    from superlidar.io import read_point_file
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    scan = read_point_file(path).cleaned()
    xyz, inten = np.asarray(scan.xyz, np.float32), np.asarray(scan.intensity, np.float32)
    keep = np.linalg.norm(xyz, axis=1) < max_range
    xyz, inten = xyz[keep], inten[keep]
    if len(xyz) < 100:
        raise InputError(f"{path}: only {len(xyz)} returns")
    pano = PanoramicProjection()
    xyz, pitch = pitch_up(xyz, pano.fov_down_deg)
    if mode == "pano":
        proj = pano.project(xyz, inten)
    else:
        proj = VirtualCameraRig().project_view(xyz, inten, "front")
    return proj.intensity, proj.depth, pitch, len(xyz)
