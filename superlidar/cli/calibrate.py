"""`superlidar calibrate`: the intensity model (paper Eq. 6-8) fitted from a calibration bag."""

from __future__ import annotations

import argparse
from pathlib import Path

from superlidar.cli.checks import (add_derived_outputs, add_inputs, add_output, float_in,
                                   nonneg_int, positive_int)
from superlidar.errors import InputError
from superlidar.intensity import fit_intensity_model, plot_calibration, wall_samples


def add_calibrate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", help="bag of a calibration session (one planar material at several "
                        "distances and angles); 'sim' makes one with the simulator")
    add_output(parser, "--out", kind="file", required=True, help="output parameters (json)")
    parser.add_argument("--rho", type=float_in(0.0, 1.0, low_open=True), default=0.2,
                        help="reflectance of the calibration material")
    parser.add_argument("--topic", default=None, help="point cloud topic (default: the only one)")
    add_output(parser, "--plot", kind="file", default=None,
               help="plot path (default: PARAMS with .png)")
    add_derived_outputs(parser, lambda a: {"--plot": (a.plot or Path(a.out).with_suffix(".png"),
                                                      "file")})
    parser.add_argument("--seed", type=nonneg_int, default=0, help="seed of the simulated session ('sim')")
    parser.add_argument("--sweeps-per-station", type=positive_int, default=2,
                        help="sweeps per wall station of the simulated session ('sim')")
    add_output(parser, "--rrd", kind="native", default=None,
               help="write a Rerun recording of the wall points")
    add_inputs(parser, "bag")


def run_calibrate(args) -> int:
    """Fit the LiDAR intensity model (paper Eq. 6-8) from a bag of one material seen at known distances
    and incidence angles, and write its constants as json plus a plot of raw vs compensated intensity."""
    from tqdm import tqdm
    from superlidar.io.atomic import write_json

    if args.bag == "sim":
        from superlidar.sim.calibration import simulate_calibration_session

        scans = simulate_calibration_session(rho=args.rho, seed=args.seed,
                                             sweeps_per_station=args.sweeps_per_station)
    else:
        from superlidar.io import read_scans
        if not Path(args.bag).exists():
            raise InputError(f"bag not found: {args.bag}")
        scans = [s.cleaned() for s in tqdm(read_scans(args.bag, args.topic), desc="reading", unit="sweep")]
    if not scans:
        raise InputError(f"no scans in {args.bag}")
    R, ca, raw = wall_samples(scans)
    fit = fit_intensity_model(R, ca, raw, rho=args.rho)
    out = Path(args.out)
    plot = Path(args.plot) if args.plot else out.with_suffix(".png")
    plot_calibration(plot, R, ca, raw, fit.model, args.rho)
    write_json(out, {"format": "superlidar-intensity/1", "model": fit.model.to_dict(),
                     "k_per_m2": fit.model.k, "rho": args.rho, "rms_counts": fit.rms,
                     "n_used": fit.n_used, "n_total": fit.n_total, "source": str(args.bag)})
    if args.rrd:
        from superlidar import viz
        with viz.recording(args.rrd, "superlidar-calibrate", name="calibrate") as rec:
            for i, s in enumerate(scans[:200]):
                viz.set_frame(rec, i, s.stamp)
                viz.log_points(rec, f"{viz.WORLD}/wall", s.xyz, s.intensity)
            viz.send_layout(rec, viz.blueprint(viz.world_view(None, "the wall's returns (sensor frame)")))
    m = fit.model
    print(f"fit: C={m.C:.1f} r_d={m.r_d * 1e3:.4f} mm d={m.d:.4f} m (k={m.k:.4f}/m^2), "
          f"rms {fit.rms:.2f} counts on {fit.n_used}/{fit.n_total} returns")
    print(f"wrote {out} and {plot}")
    return 0
