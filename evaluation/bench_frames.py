"""The 1/5/10-sweep table: the same methods fed 1, 5 and 10 accumulated sweeps, each scored
against the dense ground truth in both protocols (masked and paper)."""

from __future__ import annotations

NAME = "bench frames"


def add_arguments(p) -> None:
    from evaluation.runner import add_common

    add_common(p, "sparse,ip_fast,ours")
    p.add_argument("--frames", type=int, nargs="+", default=[1, 5, 10], choices=(1, 5, 10),
                   help="sweep counts to compare")


def run(args) -> int:
    from evaluation import runner as R
    from evaluation import tables as T

    data, samples, methods, notes = R.prepare_static(args)
    from superlidar.viz import recording

    rows = []
    with recording(args.rrd, "superlidar-bench-frames") as rec:
        for n in args.frames:
            res, _ = R.run_methods(methods, samples, f"sparse_{n}", desc=f"{n} sweeps", rec=rec,
                                   prefix=f"frames/{n}_sweeps")
            for m in methods:
                rows += R.rows_of(m, res[None][m.key], frames=n)
    rows = [r for r in rows if r["target"] == "dense_intensity"]
    cols = ["frames"] + list(T.BASE_COLUMNS)
    head = T.header(T.command_line(NAME, args), data.manifest_path, samples=len(samples),
                    mode=args.mode, split=args.split)
    T.emit("Sparse input of 1 / 5 / 10 sweeps", head, rows, cols, args.md, args.json, notes)
    return 0
