"""`superlidar bench all`: the targets judged on hand-made rows (numbers worked out here), and the
command end to end on a tiny budget (a row for every table, not-run rows for missing weights, bad
input refused in one line)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from evaluation import scoreboard as SB
from superlidar.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _densify(ours, ip_fast, ip_multi, pncnn, s2d, l3):
    rows = []
    for name, psnr in (("IP-basic (fast)", ip_fast), ("IP-basic (multiscale)", ip_multi),
                       ("pNCNN", pncnn), ("Sparse-to-Dense", s2d), ("Ours", ours)):
        rows.append({"method": name, "protocol": "masked", "psnr": psnr, "target": "dense_intensity"})
        rows.append({"method": name, "protocol": "paper", "psnr": psnr + 50, "target": "dense_intensity"})
    rows.append({"method": "Ours: L3 (compensated) vs reflectance", "protocol": "masked", "psnr": l3,
                 "target": "reflectance"})
    return rows


def _verdicts(runs):
    return {v.target.key: v for v in SB.judge_all(runs)}


def test_densifier_targets_on_worked_out_rows():
    # seed 1: ours 26.0, better IP-basic 22.0 (multiscale) -> +4.0; best learned pNCNN 25.5 -> +0.5
    # seed 2: ours 25.0, better IP-basic 21.5 (multiscale) -> +3.5; best learned S2D 24.5 -> +0.5
    runs = [SB.TableRun("densify", 1, "superlidar bench densify --seed 1",
                        rows=_densify(26.0, 21.5, 22.0, 25.5, 24.0, 19.0)),
            SB.TableRun("densify", 2, "superlidar bench densify --seed 2",
                        rows=_densify(25.0, 20.0, 21.5, 23.0, 24.5, 21.0))]
    v = _verdicts(runs)
    ip = v["psnr_vs_ip_basic"]
    assert ip.values == pytest.approx([4.0, 3.5]) and ip.mean == pytest.approx(3.75)
    assert ip.spread == pytest.approx((3.5, 4.0)) and ip.status == "fail"     # 3.75 < 4.0
    assert "IP-basic (multiscale)" in ip.detail
    assert v["psnr_vs_learned"].values == pytest.approx([0.5, 0.5]) and v["psnr_vs_learned"].status == "fail"
    assert v["l3_vs_reflectance"].mean == pytest.approx(20.0) and v["l3_vs_reflectance"].status == "pass"
    assert ip.command == "superlidar bench densify --seed S"
    # one seed passing alone: +4.0 >= 4.0
    assert _verdicts(runs[:1])["psnr_vs_ip_basic"].status == "pass"


def _loop(method, tp, fp, curve, revisits, ms=10.0, **extra):
    return {"method": method, "tp": tp, "fp": fp, "n_revisits": revisits, "pr_curve": curve,
            "ms_per_query": ms, **extra}


def test_loop_targets_on_worked_out_rows():
    rows = [
        _loop("ours", 19, 1, [[0.9, 1.0, 0.3], [0.5, 0.99, 0.5], [0.1, 0.9, 0.8]], 40, ms=20.0),
        _loop("ours", 10, 0, [[0.8, 1.0, 0.2], [0.2, 0.95, 0.6]], 60, ms=40.0),
        _loop("isc", 12, 3, [[0.9, 1.0, 0.1], [0.1, 0.8, 0.7]], 40),
        _loop("isc", 13, 2, [[0.9, 0.99, 0.1]], 60),
        _loop("iris", 14, 0, [[0.9, 1.0, 0.25]], 40),
        _loop("iris", 14, 0, [[0.9, 1.0, 0.25], [0.3, 0.98, 0.9]], 60),
        # another image source (an ablation column): never counted as ours
        _loop("ours", 500, 0, [[0.9, 1.0, 1.0]], 60, ms=1.0, source="ip_basic"),
    ]
    v = _verdicts([SB.TableRun("loops", 7, "superlidar bench loops --seed 7", rows=rows)])
    # pooled precision 29 / 30
    assert v["loops_precision_95"].mean == pytest.approx(29 / 30) and v["loops_precision_95"].status == "pass"
    assert v["loops_precision_99"].status == "fail"
    # true loops: ours 29, ISC 25, IRIS 28 -> +1
    assert v["loops_more_true"].mean == pytest.approx(1.0) and v["loops_more_true"].status == "pass"
    # recall at >= 99 %: ours (0.5 * 40 + 0.2 * 60) / 100 = 0.32; IRIS 0.25, ISC 0.1 -> +0.07
    assert v["loops_recall_gain"].mean == pytest.approx(0.07) and v["loops_recall_gain"].status == "pass"
    assert "iris" in v["loops_recall_gain"].detail
    # median of 20 and 40 ms = 30 ms: the target's bound, met
    assert v["loop_query_ms"].mean == pytest.approx(30.0) and v["loop_query_ms"].status == "pass"
    assert SB.recall_at_precision([[0.5, 0.98, 0.9]]) == 0.0


def test_loop_rows_as_bench_loops_writes_them():
    """bench loops' source column: ours on the shipped model is 'model', the descriptor baselines
    read the fused cloud; both must count (the 2026-12-25 scoreboard found neither)."""
    rows = [_loop("ours", 8, 0, [[0.9, 1.0, 0.9]], 9, source="model"),
            _loop("ours", 9, 0, [[0.9, 1.0, 1.0]], 9, source="ip_basic"),
            _loop("isc", 6, 0, [[0.9, 1.0, 0.6]], 9, source="fused cloud"),
            _loop("iris", 7, 1, [[0.9, 1.0, 0.7]], 9, source="fused cloud")]
    v = _verdicts([SB.TableRun("loops", 7, "c", rows=rows)])
    assert v["loops_precision_95"].mean == pytest.approx(1.0)
    assert v["loops_more_true"].mean == pytest.approx(1.0)        # ours 8 (model) - IRIS 7
    assert v["loops_recall_gain"].mean == pytest.approx(0.2)      # 0.9 - 0.7


def test_lane_speed_and_not_run_targets():
    lanes = [{"scenario": "day", "accuracy": 0.97, "fdr": 0.03, "fnr": 0.05, "fps": 16.0, "replay_hz": 4.0},
             {"scenario": "night", "accuracy": 0.95, "fdr": 0.05, "fnr": 0.05, "fps": 14.0, "replay_hz": 6.0}]
    speed = [{"what": "ours", "median_ms": 80.0, "bf16_native": False, "precision": "fp32"},
             {"what": "ip_fast", "median_ms": 20.0}]
    runs = [SB.TableRun("lanes", 3, "c", rows=lanes), SB.TableRun("speed", 3, "c", rows=speed),
            SB.TableRun("densify", 3, "c", status="not run", reason="no manifest")]
    v = _verdicts(runs)
    assert v["lanes_accuracy"].mean == pytest.approx(0.96) and v["lanes_accuracy"].status == "pass"
    assert v["lanes_fdr"].mean == pytest.approx(0.04) and v["lanes_fdr"].status == "pass"
    assert v["lanes_fnr"].status == "fail"
    assert v["lane_fps"].mean == pytest.approx(15.0) and v["lane_fps"].status == "pass"
    assert v["lane_replay_hz"].mean == pytest.approx(5.0) and v["lane_replay_hz"].status == "pass"
    # the CPU lacks native bf16: not run, with the figure in the reason, never a pass
    assert v["pano_densifier_ms"].status == "not run" and "80 ms" in v["pano_densifier_ms"].reason
    assert v["psnr_vs_ip_basic"].status == "not run" and "no manifest" in v["psnr_vs_ip_basic"].reason
    assert v["loops_precision_95"].status == "not run"          # its table was not run at all
    speed[0]["bf16_native"] = True
    assert _verdicts(runs)["pano_densifier_ms"].status == "pass"
    page = SB.page(SB.judge_all(runs), runs, {"command": "c", "date": "d", "machine": "m", "seeds": [3],
                                              "quick": True, "wall_s": 60.0})
    assert page.count("not run") >= 5 and "| densify | 0 of 1 |" in page


def test_aggregate_matches_rows_and_keeps_new_columns():
    a = [{"method": "Ours", "speed": 0.7, "psnr": 20.0, "new_column": 1.0, "world": 5, "curve": [1, 2]}]
    b = [{"method": "Ours", "speed": 0.7, "psnr": 24.0, "new_column": 3.0, "world": 6, "curve": [3]},
         {"method": "Ours", "speed": 1.5, "psnr": 10.0}]
    agg = SB.aggregate([a, b])
    slow = next(r for r in agg if r["speed"] == 0.7)
    assert slow["psnr"] == {"mean": 22.0, "min": 20.0, "max": 24.0, "n": 2}
    assert slow["new_column"]["mean"] == 2.0 and "world" not in slow and "curve" not in slow
    assert next(r for r in agg if r["speed"] == 1.5)["psnr"]["n"] == 1


TINY = ["--set", "densify.seed_scenes=[parking_lot_b]", "--set", "densify.seed_sweeps_gt=10",
        "--set", "densify.methods=[ip_fast,pncnn,ours]",
        "--set", "frames.seed_scenes=[parking_lot_b]", "--set", "frames.seed_sweeps_gt=10",
        "--set", "frames.methods=[ip_fast]", "--set", "frames.frames=[1,5]",
        "--set", "motion.seed_scenes=[parking_lot_b]", "--set", "motion.seed_sweeps_gt=10",
        "--set", "motion.methods=[ip_fast]",
        "--set", "real.files=[livox_detection_frame/test_data.csv]", "--set", "real.methods=[ip_fast]",
        "--set", "lanes.scenarios=[day]", "--set", "lanes.duration=1.0", "--set", "lanes.sources=[ours]",
        "--set", "loops.methods=[isc]", "--set", "loops.duration=8", "--set", "loops.conditions=[day]",
        "--set", "loops.speeds=[1.52]", "--set", "speed.reps=1", "--set", "speed.warmup=0"]


def test_bench_all_quick_tiny_budget(tmp_path, capsys):
    """Every table runs (one scene, one short drive, 10-sweep ground truth); pNCNN's checkpoint is
    left out of --weights, so the learned-baseline target is not run and says why."""
    weights = tmp_path / "weights"
    weights.mkdir()
    for name in ("densifier_pano.pt", "densifier_views.pt", "lanes_laneatt.pt"):
        (weights / name).symlink_to(ROOT / "weights" / name)
    js, md = tmp_path / "all.json", tmp_path / "all.md"
    code = main(["bench", "all", "--quick", "--seed", "4", "--weights", str(weights), "--threads", "1",
                 "--work", str(tmp_path / "work"), "--cache", str(tmp_path / "cache"),
                 "--json", str(js), "--md", str(md), *TINY])
    out = capsys.readouterr().out
    assert code == 0
    rep = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"not strict JSON: {c}"))
    runs = {r["table"]: r for r in rep["tables"]}
    assert set(runs) == set(SB.TABLES)
    for t, r in runs.items():
        assert r["status"] == "ok" and r["rows"], (t, r["reason"])
    assert rep["header"]["partial"] is None and rep["header"]["seeds"] == [4]
    targets = {t["key"]: t for t in rep["targets"]}
    assert set(targets) == {t.key for t in SB.TARGETS}
    assert targets["psnr_vs_learned"]["status"] == "not run" and "pNCNN" in targets["psnr_vs_learned"]["reason"]
    assert any("pNCNN: skipped, no checkpoint" in n for n in runs["densify"]["notes"])
    assert targets["loops_precision_95"]["status"] == "not run"      # ours was not among the methods
    ip = targets["psnr_vs_ip_basic"]
    assert ip["status"] in ("pass", "fail") and math.isfinite(ip["mean"])
    # the value is ours minus IP-basic read from the densify table's own rows
    rows = runs["densify"]["rows"]
    psnr = {r["method"]: r["psnr"] for r in rows if r["protocol"] == "masked" and r["target"] == "dense_intensity"}
    assert ip["mean"] == pytest.approx(psnr["Ours"] - psnr["IP-basic (fast)"])
    assert ip["command"].startswith("superlidar bench densify --seed S ")
    assert "Scoreboard" in out and md.read_text().startswith(out.rstrip("\n").split("\n")[0])
    # a second run in the same --work reuses every table that ran (same commands)
    code = main(["bench", "all", "--quick", "--seed", "4", "--weights", str(weights), "--threads", "1",
                 "--work", str(tmp_path / "work"), "--cache", str(tmp_path / "cache"),
                 "--set", "tables=[densify]", "--json", str(js), "--overwrite", *TINY[:6]])
    assert code == 0
    again = json.loads(js.read_text())["tables"][0]
    assert again["rows"] == rows and any("reused" in n for n in again["notes"])
    capsys.readouterr()


@pytest.mark.parametrize("argv, says", [
    (["--seed", "1", "1"], "seed twice"),
    (["--seed", "x"], "whole number"),
    ([], "--seed"),
    (["--seed", "1", "--set", "tables=[nope]"], "tables"),
    (["--seed", "1", "--weights", "missing_folder"], "not a folder"),
])
def test_bench_all_bad_input(argv, says, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "all", *argv, "--json", str(tmp_path / "a.json")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("superlidar: error:") and says in err
    assert not (tmp_path / "a.json").exists()


def test_bench_all_refuses_an_existing_output(tmp_path, capsys):
    js = tmp_path / "a.json"
    js.write_text("{}")
    assert main(["bench", "all", "--seed", "1", "--json", str(js)]) == 2
    assert "--overwrite" in capsys.readouterr().err and js.read_text() == "{}"


def test_pending_tables_are_neither_pass_nor_not_run():
    runs = [SB.TableRun("lanes", 3, "c", rows=[{"accuracy": 0.99, "fdr": 0.0, "fnr": 0.0, "fps": 20.0,
                                                "replay_hz": 9.0}])]
    v = {x.target.key: x for x in SB.judge_all(runs, pending={"lanes"})}
    assert v["lanes_accuracy"].status == "pending" and not v["lanes_accuracy"].values
    assert {x.target.key: x for x in SB.judge_all(runs)}["lanes_accuracy"].status == "pass"
