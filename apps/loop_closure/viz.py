"""The loop-closure run in Rerun: its layout and what goes in it.

Under ``loops/``: the 3D world (odometry, ground truth moved into the odometry's frame the way
the ATE aligns them, each method's optimised path, its true and false loop edges, all static; the
sensor's axes per keyframe), the keyframe panorama and the matched pair with its PnP inliers per
keyframe, the PR curve, and a text panel with the metrics table and the colour legend.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from superlidar import viz

ROOT = "loops"
# one colour per method (the PR curve's too) and per kind; RGB 0..255
METHOD_COLOURS = {"ours": (40, 150, 255), "isc": (235, 80, 235), "iris": (255, 215, 0), "sc": (150, 110, 255)}
KIND_COLOURS = {"odometry": (255, 140, 0), "ground truth": (240, 240, 240),
                "true loop": (40, 220, 90), "false loop": (255, 40, 40)}
COLOUR_NAMES = {(40, 150, 255): "blue", (235, 80, 235): "magenta", (255, 215, 0): "yellow",
                (150, 110, 255): "violet", (255, 140, 0): "orange", (240, 240, 240): "white",
                (40, 220, 90): "green", (255, 40, 40): "red"}
# the paths lie on each other where the estimate is good: each is drawn LIFT metres above the
# one before it (odometry lowest) and thinner (widths in UI points), so that all stay visible
ODOMETRY_WIDTH, GT_WIDTH, METHOD_WIDTHS = 8.0, 5.5, (3.2, 1.6, 1.0, 0.6)
EDGE_WIDTH = 2.5
LIFT = 0.08


def method_colour(method: str) -> tuple[int, int, int]:
    return METHOD_COLOURS.get(method, (200, 200, 200))


def _lines(rec, entity, strips, colour, width, layer):
    import rerun as rr

    up = np.array([0.0, 0.0, LIFT * layer])
    rec.log(entity, rr.LineStrips3D([np.asarray(s, np.float64) + up for s in strips], colors=[colour],
                                    radii=rr.Radius.ui_points(width / 2)), static=True)


def true_loop(r, d) -> bool:
    """A detection of result ``r`` is true when the ground truth puts its two keyframes within the
    run's revisit radius (without ground truth every loop counts as true)."""
    return r.gt is None or bool(np.linalg.norm(r.gt[d.query, :3, 3] - r.gt[d.match, :3, 3])
                                < r.row["radius_m"])


def summary_markdown(results) -> str:
    """The metrics table (one row per method) and the legend of the 3D world's colours."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, fmt)

    lines = ["### Loop closure", "",
             "| method | found | TP | FP | precision | recall | ATE odo (m) | ATE opt (m) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in results:
        w = r.row
        lines.append(f"| {r.method} | {w['detected']} | {f(w['tp'], 'd')} | {f(w['fp'], 'd')} | "
                     f"{f(w['precision'], '.3f')} | {f(w['recall'], '.3f')} | "
                     f"{f(w['ate_odometry'], '.3f')} | {f(w['ate_optimized'], '.3f')} |")
    name = COLOUR_NAMES.get
    lines += ["", "### Legend (3D world)", "",
              f"- **odometry**: {name(KIND_COLOURS['odometry'])}, the widest line",
              f"- **ground truth**: {name(KIND_COLOURS['ground truth'])}, moved into the odometry's "
              "frame by the ATE's alignment (Umeyama SE(3), per session)",
              f"- each path is drawn {LIFT * 100:.0f} cm above the one before it (odometry lowest) "
              "and thinner, so that paths lying on each other all show"]
    for i, r in enumerate(results):
        lines.append(f"- **optimised, {r.method}**: {name(method_colour(r.method))}")
    lines += [f"- **loop edges**: {name(KIND_COLOURS['true loop'])} true, "
              f"{name(KIND_COLOURS['false loop'])} false (ground truth farther apart than the "
              "revisit radius), between the method's optimised poses, at its path's height",
              "- **sensor**: axes at the keyframe (x red forward, y green left, z blue up)"]
    return "\n".join(lines) + "\n"


def log_loops(rec, kfset, results, pr_png: str | Path | None = None) -> None:
    """Everything of one loop-closure run (``results``: one ``experiment.Result`` per method)."""
    if rec is None:
        return
    import rerun as rr

    from .experiment import gt_in_estimate_frame

    W = viz.world(ROOT)
    kfs = kfset.keyframes
    odo, ses = kfset.poses(), kfset.sessions()
    several = len(np.unique(ses)) > 1
    ref = next((r for r in results if r.gt is not None), None)
    gt = None if ref is None else gt_in_estimate_frame(odo, ref.gt, ses)
    for s in np.unique(ses):
        m = ses == s
        tag = f"/session{s}" if several else ""
        _lines(rec, f"{W}/odometry{tag}", [odo[m, :3, 3]], KIND_COLOURS["odometry"], ODOMETRY_WIDTH, 0)
        if gt is not None:
            _lines(rec, f"{W}/ground_truth{tag}", [gt[m]], KIND_COLOURS["ground truth"], GT_WIDTH, 1)
    for i, r in enumerate(results):
        width = METHOD_WIDTHS[min(i, len(METHOD_WIDTHS) - 1)]
        _lines(rec, f"{W}/optimized/{r.method}", [r.optimized[:, :3, 3]], method_colour(r.method), width, 2 + i)
        acc = [d for d in r.run.detections if d.accepted]
        P = r.optimized[:, :3, 3]
        for flag, kind in ((True, "true"), (False, "false")):
            strips = [[P[d.match], P[d.query]] for d in acc if true_loop(r, d) == flag]
            if strips:
                _lines(rec, f"{W}/loops/{r.method}/{kind}", strips, KIND_COLOURS[f"{kind} loop"], EDGE_WIDTH, 2 + i)
    viz.log_text(rec, f"{ROOT}/summary", summary_markdown(results))
    if pr_png is not None and Path(pr_png).is_file():
        rec.log(f"{ROOT}/pr_curve", rr.EncodedImage(path=str(pr_png)), static=True)
    ours = next((r for r in results if r.method == "ours"), None)
    by_query = {d.query: d for d in ours.run.detections if d.accepted} if ours else {}
    for k, kf in enumerate(kfs):
        viz.set_frame(rec, k, kf.stamp)
        viz.log_pose(rec, f"{W}/sensor", odo[k])
        if kf.thumbnail is None:
            continue
        rec.log(f"{ROOT}/panorama", rr.Image(kf.thumbnail).compress(jpeg_quality=85))
        d = by_query.get(k)
        if d is not None and d.matches is not None and kfs[d.match].thumbnail is not None:
            top, bot = kf.thumbnail, kfs[d.match].thumbnail
            rec.log(f"{ROOT}/matches/image", rr.Image(np.vstack([top, bot])).compress(jpeg_quality=85))
            s = float(1380 // kf.thumbnail.shape[1]) if kfs[0].features is not None else 1.0
            uq, uc = d.matches
            strips = [[[a[0] / s, a[1] / s], [b[0] / s, b[1] / s + top.shape[0]]] for a, b in zip(uq, uc)]
            rec.log(f"{ROOT}/matches/inliers", rr.LineStrips2D(strips, colors=[KIND_COLOURS["true loop"]],
                                                                      radii=rr.Radius.ui_points(0.5)))
            rec.log(f"{ROOT}/matches/info", rr.TextLog(f"keyframe {k} -> {d.match}: {int(d.score)} PnP inliers"))


def loops_layout(root: str = ROOT, eye=None):
    """The loops run's views (a container, for :func:`superlidar.viz.blueprint`)."""
    import rerun.blueprint as rrb

    return rrb.Horizontal(
        viz.world_view(root, "world: odometry, ground truth, optimised paths, loop edges", eye),
        rrb.Vertical(
            rrb.Spatial2DView(name="keyframe panorama", origin=f"{root}/panorama"),
            rrb.Spatial2DView(name="matched panoramas, PnP inliers (ours)", origin=f"{root}/matches"),
            rrb.Horizontal(rrb.Spatial2DView(name="PR curve", origin=f"{root}/pr_curve"),
                           rrb.TextDocumentView(name="metrics and legend", origin=f"{root}/summary"),
                           column_shares=[1, 1.7]),
            row_shares=[1, 1.6, 2.4]),
        column_shares=[1, 1], name="loops")


def world_eye(kfset):
    """An eye over the keyframe path (for :func:`superlidar.viz.world_view`)."""
    return viz.eye_over(kfset.poses()[:, :3, 3])


def record(path, kfset, results, pr_png: str | Path | None = None, show_loop: int = -1) -> None:
    """The recording of one loop-closure run at ``path`` (its layout with it). With several
    sessions it opens on :func:`sessions_layout` (the first method's map; ``show_loop``: see
    :func:`chosen_loop`), the per-keyframe layout in a second tab."""
    several = len(np.unique(kfset.sessions())) > 1
    with viz.recording(path, "superlidar-loops", ROOT) as rec:
        log_loops(rec, kfset, results, pr_png)
        layouts = [loops_layout(eye=world_eye(kfset))]
        if several:
            log_sessions(rec, kfset, results[0], show_loop)
            eye = viz.eye_over(results[0].optimized[:, :3, 3])
            layouts.insert(0, sessions_layout(eye=eye))
        viz.send_layout(rec, viz.blueprint(*layouts, active_tab=0 if several else None))


# -- several sessions: one map -----------------------------------------------------------------------
SESSION_WIDTH = 4.0


def chosen_loop(result, show_loop: int = -1) -> int | None:
    """The loop (an index into ``result.extra["loops"]``, the ``loop`` column of
    ``loops_sessions.csv``) a multi-session recording shows: ``show_loop`` itself, or for -1
    the loop between sessions with the highest score (ours: PnP inliers), else None."""
    loops = result.extra.get("loops", [])
    if show_loop >= 0:
        return show_loop if show_loop < len(loops) else None
    sessions = result.extra["graph"].sessions
    between = [i for i, d in enumerate(loops) if sessions[d.query] != sessions[d.match]
               and i not in result.extra["graph"].dropped]
    return max(between, key=lambda i: (loops[i].score, -i)) if between else None


def sessions_markdown(result, chosen: int | None, bags=None) -> str:
    """What the sessions tab says: which sessions joined, their ATE, the chosen loop, legend."""
    from .sessions import map_ate, session_colour

    graph = result.extra["graph"]
    ses = np.asarray(graph.sessions)
    ate = map_ate(result.optimized, result.gt, ses, graph.joined) if result.gt is not None else {}
    lines = ["### Sessions in one map", "", f"method: {result.method}; frame: session 0's odometry", "",
             "| session | keyframes | joined | ATE (m) | alignment |", "|---|---|---|---|---|"]
    for s in np.unique(ses):
        a = ate.get(int(s))
        lines.append(f"| {s} | {int((ses == s).sum())} | {'yes' if graph.joined[int(s)] else '**no**'} | "
                     f"{'-' if a is None else format(a[0], '.3f')} | {'-' if a is None else a[1]} |")
    loops = result.extra["loops"]
    n_between = sum(ses[d.query] != ses[d.match] for d in loops)
    lines += ["", f"loops: {len(loops)} ({n_between} between sessions), dropped by the staged solve: "
              f"{len(graph.dropped)}"]
    if chosen is not None:
        d = loops[chosen]
        inl = len(d.matches[0]) if d.matches is not None else 0
        lines += ["", f"**shown loop {chosen}**: keyframe {d.query} (session {ses[d.query]}, above) "
                  f"-> {d.match} (session {ses[d.match]}, below), score {d.score:g}, {inl} inlier matches"]
    name = COLOUR_NAMES.get
    lines += ["", "### Legend", ""]
    lines += [f"- session {s}: {_colour_word(session_colour(s))}" for s in np.unique(ses)]
    lines += [f"- loop edges: {name(KIND_COLOURS['true loop'])} between sessions, grey within one, "
              f"{name(KIND_COLOURS['false loop'])} dropped by the staged solve; the shown loop white, wide",
              "- **before**: each session's odometry in its own frame (every bag starts at identity)",
              "- **after**: the optimised trajectories and the merged map in the first session's frame"]
    return "\n".join(lines) + "\n"


def _colour_word(rgb) -> str:
    return {(255, 170, 40): "amber", (60, 160, 255): "blue", (90, 220, 110): "green",
            (230, 80, 200): "pink"}.get(tuple(rgb), str(tuple(rgb)))


def log_sessions(rec, kfset, result, show_loop: int = -1, max_points: int = 300_000) -> None:
    """A multi-session run of one method (``result``): under ``loops/world/sessions/before`` each
    session's odometry in its own frame, under ``.../after`` the optimised trajectories, the loop
    edges and the merged map in the first session's frame, and under ``loops/sessions`` the
    chosen loop's two panoramas (query above, match below) with their PnP inlier matches and the
    summary; all static."""
    if rec is None:
        return
    import rerun as rr

    from .sessions import merged_map, session_colour

    W = f"{viz.world(ROOT)}/sessions"
    ses = kfset.sessions()
    odo, opt = result.odometry, result.optimized
    graph = result.extra["graph"]
    for s in np.unique(ses):
        m = ses == s
        _lines(rec, f"{W}/before/session{s}", [odo[m, :3, 3]], session_colour(s), SESSION_WIDTH, 0)
        _lines(rec, f"{W}/after/session{s}", [opt[m, :3, 3]], session_colour(s), SESSION_WIDTH, 0)
    loops = result.extra["loops"]
    P = opt[:, :3, 3]
    groups = {"between": [], "within": [], "dropped": []}
    for i, d in enumerate(loops):
        kind = "dropped" if i in graph.dropped else ("between" if ses[d.query] != ses[d.match] else "within")
        groups[kind].append([P[d.match], P[d.query]])
    colours = {"between": KIND_COLOURS["true loop"], "within": (150, 150, 150), "dropped": KIND_COLOURS["false loop"]}
    for kind, strips in groups.items():
        if strips:
            _lines(rec, f"{W}/after/loops/{kind}", strips, colours[kind], EDGE_WIDTH, 1)
    xyz, sid = merged_map(kfset, opt, 0.2)
    if len(xyz):
        keep = np.linspace(0, len(xyz) - 1, min(len(xyz), max_points)).astype(np.int64)
        rgb = np.array([session_colour(s) for s in range(256)], np.uint8)[sid[keep]]
        rec.log(f"{W}/after/map", rr.Points3D(xyz[keep], colors=rgb, radii=rr.Radius.ui_points(1.0)),
                static=True)
    chosen = chosen_loop(result, show_loop)
    viz.log_text(rec, f"{ROOT}/sessions/summary", sessions_markdown(result, chosen))
    if chosen is None:
        return
    d = loops[chosen]
    _lines(rec, f"{W}/after/chosen", [[P[d.match], P[d.query]]], (255, 255, 255), 3 * EDGE_WIDTH, 1)
    kq, kc = kfset.keyframes[d.query], kfset.keyframes[d.match]
    if kq.thumbnail is None or kc.thumbnail is None:
        return
    top, bot = kq.thumbnail, kc.thumbnail
    rec.log(f"{ROOT}/sessions/chosen/image", rr.Image(np.vstack([top, bot])), static=True)
    if d.matches is not None:
        sc = 1380.0 / top.shape[1]            # the features' panorama is 1380 columns wide
        uq, uc = d.matches
        strips = [[[a[0] / sc, a[1] / sc], [b[0] / sc, b[1] / sc + top.shape[0]]] for a, b in zip(uq, uc)]
        rec.log(f"{ROOT}/sessions/chosen/inliers",
                rr.LineStrips2D(strips, colors=[KIND_COLOURS["true loop"]], radii=rr.Radius.ui_points(0.6)),
                static=True)


def sessions_layout(root: str = ROOT, eye=None):
    """The multi-session views: before and after in 3D, the chosen loop and the summary."""
    import rerun.blueprint as rrb

    w = f"{root}/world/sessions"
    return rrb.Horizontal(
        rrb.Vertical(
            viz.world_view(root, "after: one pose graph, the first session's frame (map, loop edges)",
                           eye, contents=[f"+ {w}/after/**"]),
            viz.world_view(root, "before: each session's odometry in its own frame", eye,
                           contents=[f"+ {w}/before/**"]),
            row_shares=[1.6, 1]),
        rrb.Vertical(
            rrb.Spatial2DView(name="chosen loop: query panorama above, match below, PnP inliers",
                              origin=f"{root}/sessions/chosen"),
            rrb.TextDocumentView(name="sessions", origin=f"{root}/sessions/summary"),
            row_shares=[1, 1.2]),
        column_shares=[1.2, 1], name="sessions")


def plot_pr(curves: dict[str, np.ndarray], path, title: str = "") -> None:
    """PR curves {label: (M,3) [threshold, precision, recall]} to a PNG (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from superlidar.io.atomic import atomic_path

    # one colour per method, one line style per condition ("method (condition)" labels)
    colours = {m: tuple(c / 255 for c in rgb) for m, rgb in METHOD_COLOURS.items()}
    styles = ["-", "--", ":", "-."]
    conds: list[str] = []
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for label, c in curves.items():
        if not len(c):
            continue
        method, _, cond = label.partition(" (")
        if cond not in conds:
            conds.append(cond)
        ax.plot(c[:, 2], c[:, 1], label=label, color=colours.get(method),
                ls=styles[conds.index(cond) % len(styles)], lw=1.6, alpha=0.85)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    if conds:
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=8)
    else:   # no method had a candidate pair to sweep a threshold over
        ax.text(0.5, 0.5, "no candidate pairs", ha="center", va="center", transform=ax.transAxes)
    ax.set_title(title)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
