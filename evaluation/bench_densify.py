"""Table I: densification methods compared (IP-basic, pNCNN, Sparse-to-Dense, LiDAR-Net, the
authors' released network, ours without AFM / without DCM / full) on the static test samples.

Every method reads the same sparse input (``--frames`` sweeps) and is scored against the dense
ground truth in both protocols (masked: GT returns only; paper: all pixels, the authors' way).
Methods with a compensated output (L3) get two more rows against the true surface reflectance.
Learned rows load their checkpoints from ``--weights``; a missing one is skipped with a note.
"""

from __future__ import annotations

from pathlib import Path

NAME = "bench densify"


def add_arguments(p) -> None:
    from evaluation.runner import TABLE1, add_common

    add_common(p, ",".join(TABLE1))
    p.add_argument("--frames", type=int, choices=(1, 5, 10), default=5, help="sweeps in the sparse input")
    p.add_argument("--fig", type=Path, default=None,
                   help="also draw Fig. 8 / Fig. 7 style PNGs of the first sample into this folder")


def run(args) -> int:
    from evaluation import runner as R
    from evaluation import tables as T

    data, samples, methods, notes = R.prepare_static(args)
    from superlidar.viz import recording

    with recording(args.rrd, "superlidar-bench-densify") as rec:
        res, first = R.run_methods(methods, samples, f"sparse_{args.frames}", keep_first=args.fig is not None,
                                   desc="Table I", rec=rec, prefix="densify")
    rows = []
    for m in methods:
        rows += R.rows_of(m, res[None][m.key], frames=args.frames)
    cols = list(T.BASE_COLUMNS) + ["target"]
    head = T.header(T.command_line(NAME, args), data.manifest_path, samples=len(samples),
                    mode=args.mode, split=args.split, input=f"{args.frames} sweeps")
    notes.append("masked: pixels with a ground-truth return, fixed scale raw/255; paper: all pixels, GT "
                 "min-max normalised per image (the authors' code); time: median per image, batch 1")
    T.emit("Table I: densification", head, rows, cols, args.md, args.json, notes)
    if args.fig is not None and first is not None:
        from evaluation.figures import figures_from_outputs

        for p in figures_from_outputs(first, methods, args.fig, args.mode):
            print(f"figure: {p}")
    return 0
