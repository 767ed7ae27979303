"""Loop closure: PnP on panoramas, pose graph, baselines, metrics (issue 6 'done means').

Every expected number comes from the construction of the data (a known relative pose between two
renders of one synthetic room, a known drift), from hand arithmetic, or from evo.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from apps.loop_closure.database import BowDatabase
from apps.loop_closure.evaluate import ate_from_tum, ate_rmse, loop_metrics
from apps.loop_closure.iris import Iris
from apps.loop_closure.isc import ISC
from apps.loop_closure.orb import OrbExtractor
from apps.loop_closure.pose_graph import PoseGraphConfig, optimize_trajectory
from apps.loop_closure.scan_context import ScanContext
from apps.loop_closure.synthetic import BoxRoom, pose
from apps.loop_closure.verify import bearing_angles, p3p_bearings, verify, verify_at_pose, yaw_consistent
from apps.loop_closure.vocabulary import Vocabulary, train_vocabulary


def _pose_error(T_est, T_true):
    E = np.linalg.inv(T_true) @ T_est
    ang = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
    return float(np.linalg.norm(E[:3, 3])), float(ang)


@pytest.fixture(scope="module")
def room():
    return BoxRoom(lo=(-6.0, -4.0, -0.8), hi=(6.0, 4.0, 2.4), seed=3)


@pytest.fixture(scope="module")
def extractor():
    return OrbExtractor()


@pytest.mark.parametrize("query_pose", [pose(1.3, -0.4, 0.05, yaw_deg=115, roll_deg=1.0),
                                        pose(-0.6, 0.9, -0.03, yaw_deg=-170, pitch_deg=-1.5)])
def test_pnp_recovers_known_relative_pose(room, extractor, query_pose):
    """Two exact renders of one room; the relative pose is known by construction (yaws of 105 and
    180 deg put most matches behind the candidate's forward axis: a pinhole would fail)."""
    cand_pose = pose(0.5, 0.3, 0.0, yaw_deg=10)
    fc = extractor.extract(*room.render(cand_pose))
    fq = extractor.extract(*room.render(query_pose, noise=0.01))
    v = verify(fq, fc)
    assert v.ok, v.reason
    dt, dr = _pose_error(v.candidate_T_query, np.linalg.inv(cand_pose) @ query_pose)
    assert dt < 0.05 and dr < 1.0, (dt, dr)
    # inliers lie all around the sphere, including behind the candidate sensor (x < 0)
    behind = fc.bearings[v.matches.candidate[v.inliers], 0] < 0
    assert behind.sum() >= 10
    # a covariance that is symmetric positive definite, with a rotation sigma under 1 deg
    w = np.linalg.eigvalsh(v.covariance)
    assert np.all(w > 0) and np.allclose(v.covariance, v.covariance.T)
    assert np.sqrt(np.diag(v.covariance)[:3]).max() < np.radians(1.0)


def test_p3p_on_bearings_behind_the_sensor():
    """Three points behind the sensor (x < 0), exact bearings: one P3P solution is the truth."""
    T = pose(0.4, -0.2, 0.1, yaw_deg=30, roll_deg=5)
    X = np.array([[-3.0, 1.0, 0.5], [-4.0, -1.5, 1.0], [-2.5, 0.2, -0.4]])
    p = X @ T[:3, :3].T + T[:3, 3]
    b = p / np.linalg.norm(p, axis=1, keepdims=True)
    sols = p3p_bearings(X, b)
    errs = [_pose_error(S, T) for S in sols]
    assert min(e[0] for e in errs) < 1e-6 and min(e[1] for e in errs) < 1e-4
    assert np.allclose(bearing_angles(T, X, b), 0.0, atol=1e-7)


def test_quartic_roots_are_the_roots_it_was_built_from():
    """Ferrari's method on quartics multiplied out from known roots (real ones and complex
    pairs, any leading coefficient): every root comes back, to 1e-7."""
    from apps.loop_closure.verify import _quartic_roots

    rng = np.random.default_rng(4)
    re, im = np.empty(4), np.empty(4)
    for roots in ([1, -1, 2, -2], [1j, -1j, 2, -2], [1j, -1j, 2j, -2j], [1 + 1j, 1 - 1j, -1 + 1j, -1 - 1j]):
        c = np.poly(np.array(roots, complex)).real[::-1]          # biquadratics: no cubic term
        _quartic_roots(*c, re, im)
        got = re + 1j * im
        assert all(np.min(np.abs(got - r)) < 1e-9 for r in roots), (roots, got)
    for trial in range(500):
        kind = trial % 3                          # 4 real, 2 real + a pair, two pairs
        if kind == 0:
            roots = rng.uniform(-5, 5, 4).astype(complex)
        elif kind == 1:
            z = complex(rng.uniform(-5, 5), rng.uniform(0.2, 3))
            roots = np.array([*rng.uniform(-5, 5, 2), z, z.conjugate()])
        else:
            z, w = (complex(rng.uniform(-5, 5), rng.uniform(0.2, 3)) for _ in range(2))
            roots = np.array([z, z.conjugate(), w, w.conjugate()])
        if kind == 0 and np.min(np.diff(np.sort(roots.real))) < 0.1:
            continue                               # a near double root is ill-conditioned
        lead = rng.choice([-1, 1]) * rng.uniform(0.1, 10)
        c = (lead * np.poly(roots)).real[::-1]    # ascending coefficients
        _quartic_roots(*c, re, im)
        got = re + 1j * im
        for r in roots:
            assert np.min(np.abs(got - r)) < 1e-7 * (1 + abs(r)), (trial, roots, got)


def test_p3p_on_degenerate_samples_gives_no_pose_and_no_error():
    """Coincident or collinear points and a repeated bearing have no pose: P3P returns none
    (and raises nothing: its compiled divisions follow numpy's rules)."""
    from apps.loop_closure.verify import p3p_batch

    b = np.eye(3)
    X = np.array([[[1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]],          # two points coincide
                  [[1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]],          # collinear
                  [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]])
    bb = np.stack([b, b, np.array([[1.0, 0, 0], [1.0, 0, 0], [0, 0, 1.0]])])   # last: a bearing twice
    T, sample = p3p_batch(X, bb)
    assert len(T) == len(sample) and np.isfinite(T).all()
    assert not np.isin(sample, [0, 1]).any()


def test_batched_p3p_recovers_every_random_pose():
    """2,000 random rotations, translations and point triples, bearings anywhere on the sphere:
    among each sample's solutions one is the true pose, and every solution reprojects its three
    points exactly."""
    from scipy.spatial.transform import Rotation

    from apps.loop_closure.verify import p3p_batch

    rng = np.random.default_rng(7)
    n = 2000
    R = Rotation.random(n, random_state=8).as_matrix()
    t = rng.normal(0, 2, (n, 3))
    X = rng.normal(0, 5, (n, 3, 3))
    P = np.einsum("bij,bkj->bki", R, X) + t[:, None]
    b = P / np.linalg.norm(P, axis=2, keepdims=True)
    T, sample = p3p_batch(X, b)
    err = np.full(n, np.inf)
    for k, i in enumerate(sample):
        err[i] = min(err[i], np.abs(T[k, :3, :3] - R[i]).max() + np.abs(T[k, :3, 3] - t[i]).max())
    assert np.quantile(err, 0.999) < 1e-6 and err.max() < 1e-3
    assert 1 <= len(sample) / n <= 4
    for k, i in enumerate(sample):
        assert bearing_angles(T[k], X[i], b[i]).max() < 1e-5


def _perturbed(T, dt, dyaw_deg):
    """``T`` moved by ``dt`` (m, along x) and turned by ``dyaw_deg`` about z (in its own frame)."""
    return T @ pose(dt, 0.0, 0.0, yaw_deg=dyaw_deg)


def test_verify_at_a_predicted_pose_recovers_the_true_one(room, extractor):
    """A loop's continuation: a prediction 15 cm and 1 deg off is corrected to the true relative
    pose by matching along it (no RANSAC); a prediction of another place finds nothing."""
    cand_pose = pose(0.5, 0.3, 0.0, yaw_deg=10)
    query_pose = pose(1.3, -0.4, 0.05, yaw_deg=115)
    fc = extractor.extract(*room.render(cand_pose))
    fq = extractor.extract(*room.render(query_pose, noise=0.01))
    truth = np.linalg.inv(cand_pose) @ query_pose
    v = verify_at_pose(fq, fc, _perturbed(truth, 0.15, 1.0))
    assert v.ok, v.reason
    dt, dr = _pose_error(v.candidate_T_query, truth)
    assert dt < 0.05 and dr < 1.0, (dt, dr)
    assert v.n_inliers >= 25 and v.covariance is not None
    wrong = verify_at_pose(fq, fc, _perturbed(truth, 0.0, 90.0))     # a quarter turn off
    assert not wrong.ok


def test_a_loop_predicts_its_next_keyframe_by_odometry():
    """``continuation``: with exact odometry and the previous loop's exact pose, the predicted
    pose is the true relative pose of the next query to the nearest candidate; no prediction
    without a loop at the previous keyframe, or when the near places are inside the window."""
    from apps.loop_closure.detect import DetectConfig, continuation

    # out along x (keyframes 0-9, 1 m apart), back 1 m beside the path, facing -x (10-19)
    out = [pose(float(i), 0.0, 0.0) for i in range(10)]
    back = [pose(float(9 - i), 1.0, 0.0, yaw_deg=180) for i in range(10)]
    poses = np.stack(out + back)
    stamps = np.arange(20) * 10.0
    sessions = np.zeros(20, int)
    cfg = DetectConfig(exclusion_s=30.0)
    q_prev, c_prev = 14, 5                       # keyframe 14 is at x = 5: it saw keyframe 5
    last = (q_prev, c_prev, np.linalg.inv(poses[c_prev]) @ poses[q_prev])
    k, T = continuation(poses, stamps, sessions, last, 15, cfg)
    assert k == 4                                # keyframe 15 is at x = 4, beside keyframe 4
    np.testing.assert_allclose(T, np.linalg.inv(poses[4]) @ poses[15], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.0, 1.0, 0.0], atol=1e-12)
    assert continuation(poses, stamps, sessions, last, 16, cfg) is None     # no loop at 15
    assert continuation(poses, stamps, sessions, None, 15, cfg) is None
    far = DetectConfig(exclusion_s=200.0)       # every earlier keyframe inside the window
    assert continuation(poses, stamps, sessions, last, 15, far) is None


def test_verify_rejects_a_different_place(extractor):
    a = BoxRoom(seed=11).render(pose(0, 0, 0))
    b = BoxRoom(lo=(-9, -3, -0.8), hi=(4, 5, 2.8), seed=12).render(pose(0, 0, 0))
    v = verify(extractor.extract(*b), extractor.extract(*a))
    assert not v.ok


def _bearing(az_deg, el_deg):
    az, el = np.radians(az_deg), np.radians(el_deg)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)


def test_yaw_gate_keeps_the_matches_that_share_one_azimuth_shift():
    """30 matches shifted by 358 +- 4 deg (the cluster wraps through 0), 40 look-alikes shifted by
    30-330 deg more: the gate (window 15 deg) returns exactly the 30, whatever their elevations."""
    rng = np.random.default_rng(5)
    az = rng.uniform(-180, 180, 70)
    shift = np.r_[358 + rng.uniform(-4, 4, 30), 358 + rng.uniform(30, 330, 40)]
    bq = _bearing(az, rng.uniform(-7, 50, 70))
    bc = _bearing(az + shift, rng.uniform(-7, 50, 70))
    keep = yaw_consistent(bq, bc, np.radians(15.0))
    assert keep.tolist() == list(range(30))
    assert len(yaw_consistent(bq[:0], bc[:0], 0.1)) == 0


# A noise model loose enough for the square's odometry (a systematic 2 % scale error and 0.15 deg
# of yaw per 1 m step, which accumulate linearly: far worse than the KISS-ICP drift measured on
# the simulator's drives, which the defaults describe) and its exact loops.
SQUARE_GRAPH = PoseGraphConfig(odom_sigmas=(0.01,) * 3 + (0.05,) * 3, loop_min_sigmas=(0.01,) * 3 + (0.05,) * 3)


def _square(step_yaw_bias_deg=0.15, scale=1.02):
    gt, x, y, yaw = [], 0.0, 0.0, 0.0
    for _ in range(4):
        for _ in range(10):
            gt.append(pose(x, y, 0, yaw))
            x += np.cos(np.radians(yaw))
            y += np.sin(np.radians(yaw))
        yaw += 90
    gt.append(pose(x, y, 0, yaw))
    gt = np.array(gt)
    odo = [gt[0]]
    for k in range(1, len(gt)):
        rel = np.linalg.inv(gt[k - 1]) @ gt[k]
        rel[:3, 3] *= scale
        odo.append(odo[-1] @ rel @ pose(0, 0, 0, step_yaw_bias_deg))
    return gt, np.array(odo)


@pytest.mark.parametrize("method", ["lm", "isam2"])
def test_one_correct_loop_reduces_ate(method):
    gt, odo = _square()
    n = len(gt) - 1
    ate_odo = ate_rmse(odo, gt)
    assert ate_odo > 0.15
    loop = (0, n, np.linalg.inv(gt[0]) @ gt[n], None)
    opt = np.array(optimize_trajectory(list(odo), [loop], SQUARE_GRAPH, method=method))
    assert ate_rmse(opt, gt) < 0.8 * ate_odo
    # the loop pulls the end back to the start: end-point error shrinks a lot
    assert np.linalg.norm(opt[n, :3, 3] - opt[0, :3, 3]) < 0.3 * np.linalg.norm(odo[n, :3, 3] - odo[0, :3, 3])


def test_wrong_loop_under_robust_kernel_does_not_wreck():
    gt, odo = _square()
    n = len(gt) - 1
    good = (0, n, np.linalg.inv(gt[0]) @ gt[n], None)
    wrong = (5, 25, np.eye(4), None)          # poses 5 and 25 are 10 m apart in truth
    ate_odo = ate_rmse(odo, gt)
    ate_good = ate_rmse(np.array(optimize_trajectory(list(odo), [good], SQUARE_GRAPH)), gt)
    ate_both = ate_rmse(np.array(optimize_trajectory(list(odo), [good, wrong], SQUARE_GRAPH)), gt)
    ate_wrong = ate_rmse(np.array(optimize_trajectory(list(odo), [wrong], SQUARE_GRAPH)), gt)
    assert ate_both < 1.05 * ate_good
    assert ate_wrong < 1.1 * ate_odo
    # without the kernel the same wrong loop does wreck the trajectory (the kernel is what helps)
    plain = optimize_trajectory(list(odo), [good, wrong], dataclasses.replace(SQUARE_GRAPH, robust="none"))
    assert ate_rmse(np.array(plain), gt) > 3 * ate_odo


def test_isc_iris_sc_prefer_the_revisit():
    room = BoxRoom(lo=(-15, -8, -0.8), hi=(15, 8, 3.0), seed=1)
    a = room.points(pose(-8, 1, 0, 0))
    revisit = room.points(pose(-7.6, 1.3, 0, 60))
    other = room.points(pose(8, -3, 0, 20))
    for m in (ISC(), Iris(), ScanContext()):
        da, dr, do = (m.describe(*p) for p in (a, revisit, other))
        s_rev, shift = m.similarity(dr, da)
        s_other, _ = m.similarity(do, da)
        assert s_rev > s_other, m.name
    # ISC's best column shift recovers the 60 deg yaw (sectors of 6 deg, either sign convention)
    isc = ISC()
    _, shift = isc.similarity(isc.describe(*revisit), isc.describe(*a))
    assert min(abs(shift - 10), abs(shift - 50)) <= 1


def test_vocabulary_descends_to_the_nearest_child_by_hamming_distance():
    """A hand-made two-level tree: root -> A (all zeros), B (all ones); A -> words 0 (zeros),
    1 (first 64 bits set); B -> words 2 (ones), 3 (last 64 bits clear). Each descriptor's word
    follows from counting bits by hand."""
    z, o = np.zeros(32, np.uint8), np.full(32, 255, np.uint8)
    first64, last64_clear = z.copy(), o.copy()
    first64[:8], last64_clear[24:] = 255, 0
    nodes = np.stack([z, o, z, first64, o, last64_clear])          # A, B, w0, w1, w2, w3
    children = np.array([[2, 3], [4, 5], [-1, -1], [-1, -1], [-1, -1], [-1, -1], [0, 1]])
    voc = Vocabulary(nodes, children, np.array([-1, -1, 0, 1, 2, 3]), np.ones(4, np.float32), {})
    q = np.zeros((4, 32), np.uint8)
    q[1, :6] = 255          # 48 bits set: A (48 < 208), then w1 (16 from it vs 48 from w0)
    q[2, :20] = 255         # 160 bits set: B (96 < 160), then w3 (32 vs 96 from w2)
    q[3, :] = 255
    q[3, 0] = 0             # 248 bits: B (8 < 248), then w2 (8 vs 72 from w3)
    assert voc.quantize(q).tolist() == [0, 1, 3, 2]
    assert voc.quantize(np.zeros((0, 32), np.uint8)).shape == (0,)


def test_bow_query_finds_the_revisit_outside_the_exclusion_window(extractor):
    """Keyframes along a corridor of rooms; the revisit of keyframe 0 is the best match."""
    rooms = [BoxRoom(lo=(-5, -4, -0.8), hi=(5, 4, 2.6), seed=s) for s in range(5)]
    feats = [extractor.extract(*r.render(pose(0.5, 0.2, 0, 30 * i))) for i, r in enumerate(rooms)]
    train = [extractor.extract(*BoxRoom(seed=100 + s).render(pose(0, 0, 0))).desc for s in range(4)]
    voc = train_vocabulary(train + [f.desc for f in feats], k=8, depth=3, seed=0)
    db = BowDatabase(voc.size)
    for i, f in enumerate(feats):
        db.add(*voc.bow(f.desc), stamp=10.0 * i)
    q = extractor.extract(*rooms[0].render(pose(0.9, -0.3, 0.02, 100)))
    got = db.query(*voc.bow(q.desc), stamp=45.0, exclusion_s=30.0, min_score=0.0)
    assert got[0].index == 0
    assert all(c.index not in (2, 3, 4) or c.score < got[0].score for c in got)
    # within the window, keyframe 0 is not offered
    got = db.query(*voc.bow(q.desc), stamp=5.0, exclusion_s=30.0, min_score=0.0)
    assert all(c.index >= 4 for c in got)


def test_database_scores_are_the_l1_scores_of_dense_vectors():
    """The inverted index's score of a query against each keyframe equals DBoW's L1 score
    sum_w min(q_w, k_w) worked out on dense vectors (words given in any order)."""
    rng = np.random.default_rng(2)
    V = 50
    dense = np.zeros((7, V), np.float32)
    db = BowDatabase(V)
    for i in range(7):
        words = rng.choice(V, int(rng.integers(0, 20)), replace=False)      # unsorted; one may be empty
        dense[i, words] = rng.random(len(words)).astype(np.float32)
        db.add(words, dense[i, words], stamp=float(i))
    q = np.zeros(V, np.float32)
    qw = rng.choice(V, 15, replace=False)
    q[qw] = rng.random(15).astype(np.float32)
    want = np.minimum(dense, q).sum(1)
    assert np.allclose(db.scores(qw, q[qw]), want, rtol=1e-6, atol=0)
    assert np.array_equal(db.scores(np.zeros(0, np.int64), np.zeros(0, np.float32)), np.zeros(7))


def test_loop_metrics_by_hand():
    # 6 keyframes on a line; 4 and 5 revisit 0 and 1; stamps 10 s apart, exclusion 25 s
    pos = np.array([[0, 0, 0], [2, 0, 0], [10, 0, 0], [20, 0, 0], [0.5, 0, 0], [2.5, 1, 0]], float)
    st = np.arange(6) * 10.0
    det = [(4, 0, 0.9), (5, 2, 0.8), (5, 1, 0.5)]
    m = loop_metrics(det, pos, st, radius=3.0, exclusion_s=25.0)
    assert (m.detected, m.tp, m.fp, m.n_revisits) == (3, 2, 1, 2)
    assert m.precision == pytest.approx(2 / 3) and m.recall == pytest.approx(1.0)
    # sweep: at 0.9 -> P=1, R=.5 (F1 .667); 0.8 -> P=.5, R=.5; 0.5 -> P=2/3, R=1 (F1 .8)
    assert m.max_f1 == pytest.approx(0.8)


def test_ate_agrees_with_evo(tmp_path):
    from evo.core import sync
    from evo.core.metrics import PoseRelation
    from evo.main_ape import ape
    from evo.tools import file_interface

    from superlidar.odometry import write_tum

    gt, odo = _square(0.4, 1.03)
    stamps = np.arange(len(gt)) * 0.5 + 1000.0
    # the estimate in another world frame: a rigid transform must not change the ATE
    W = pose(3.0, -2.0, 0.5, yaw_deg=40, roll_deg=3)
    est = np.array([W @ T for T in odo])
    write_tum(tmp_path / "gt.tum", stamps, gt)
    write_tum(tmp_path / "est.tum", stamps, est)
    ours = ate_from_tum(tmp_path / "est.tum", tmp_path / "gt.tum")
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    es = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    ref, es = sync.associate_trajectories(ref, es)
    theirs = ape(ref, es, PoseRelation.translation_part, align=True).stats["rmse"]
    assert abs(ours - theirs) < 1e-6
    assert ours == pytest.approx(ate_rmse(odo, gt), abs=1e-6)
    # a pure rigid transform of the truth has zero ATE (hand value)
    assert ate_rmse(np.array([W @ T for T in gt]), gt) < 1e-9


def test_descriptor_matching_is_the_mutual_ratio_tested_nearest_neighbour():
    """Against a plain loop over unpacked bits: a query keeps its nearest candidate when the
    nearest is <= 0.8 x the second nearest, <= 64 bits away, and that candidate's own nearest
    query is it."""
    from apps.loop_closure.hamming import as_words64, distance64, hamming_matrix, nearest_two
    from apps.loop_closure.verify import VerifyConfig, match_descriptors

    rng = np.random.default_rng(5)
    cand = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    query = cand[rng.permutation(40)[:25]].copy()
    flip = rng.random((25, 256)) < rng.uniform(0, 0.3, (25, 1))      # 0-30 % of the bits flipped
    query = np.packbits(np.unpackbits(query, axis=1) ^ flip, axis=1)
    query[3] = query[2]                                               # a tie between two queries
    bits_q, bits_c = np.unpackbits(query, axis=1), np.unpackbits(cand, axis=1)
    D = np.array([[int((bq != bc).sum()) for bc in bits_c] for bq in bits_q])
    assert np.array_equal(hamming_matrix(query, cand), D)
    far = np.array([[int((bq != bc).sum()) for bc in np.unpackbits(~query, axis=1)] for bq in bits_q])
    assert far.max() == 256 and np.array_equal(hamming_matrix(query, ~query), far)
    assert distance64(as_words64(query), 7, as_words64(cand), 11) == D[7, 11]
    nn = nearest_two(query, cand)
    assert np.array_equal(nn.best, D.argmin(1)) and np.array_equal(nn.d1, D.min(1))
    assert np.array_equal(nn.d2, np.sort(D, axis=1)[:, 1]) and np.array_equal(nn.col_best, D.argmin(0))
    assert nearest_two(~query[:1], query[:1]).d1.tolist() == [256]          # the largest distance
    for n in (1, 2, 3, 5, 6, 7):                    # queries in blocks of four and the rest
        part = nearest_two(query[:n], cand)
        assert np.array_equal(part.best, D[:n].argmin(1)) and np.array_equal(part.col_best, D[:n].argmin(0))
        assert np.array_equal(part.d2, np.sort(D[:n], axis=1)[:, 1])
    want = []
    for i in range(len(query)):
        order = np.argsort(D[i], kind="stable")
        j, d1, d2 = order[0], D[i, order[0]], D[i, order[1]]
        if d1 <= 0.8 * d2 and d1 <= 64 and np.argmin(D[:, j]) == i:
            want.append((i, j))
    got = match_descriptors(query, cand, VerifyConfig(ratio=0.8))
    assert list(zip(got.query.tolist(), got.candidate.tolist())) == want
    assert 5 < len(want) < 25                        # the test exercises both outcomes


def test_guided_matching_recovers_look_alikes_the_ratio_test_drops():
    """A place seen again at a known pose: every query keypoint has its true counterpart in the
    candidate (a few bits flipped) and a look-alike elsewhere in the panorama (as many bits
    flipped). The ratio test must drop most of them; matching along the true pose keeps every
    true pair and no look-alike."""
    from apps.loop_closure.orb import Features
    from apps.loop_closure.verify import VerifyConfig, guided_matches, match_descriptors

    rng = np.random.default_rng(7)
    n = 60
    T = pose(0.8, -0.3, 0.05, yaw_deg=150)                 # candidate_T_query
    X = rng.normal(size=(n, 3)) * 6.0
    X[:, 2] = rng.uniform(-0.5, 2.0, n)
    p = X @ T[:3, :3].T + T[:3, 3]
    b_true = p / np.linalg.norm(p, axis=1, keepdims=True)
    b_alike = -b_true                                       # the far side of the panorama
    desc_q = rng.integers(0, 256, (n, 32), dtype=np.uint8)

    def flipped(k):
        bits = np.unpackbits(desc_q, axis=1)
        for row in bits:
            row[rng.choice(256, k, replace=False)] ^= 1
        return np.packbits(bits, axis=1)

    desc_c = np.concatenate([flipped(10), flipped(11)])
    bq = X / np.linalg.norm(X, axis=1, keepdims=True)
    query = Features(np.zeros((n, 2), np.float32), desc_q, bq, X, np.ones(n, np.float32),
                     np.zeros(n, np.int32))
    cand = Features(np.zeros((2 * n, 2), np.float32), desc_c, np.concatenate([b_true, b_alike]),
                    np.zeros((2 * n, 3)), np.ones(2 * n, np.float32), np.zeros(2 * n, np.int32))
    cfg = VerifyConfig()
    assert len(match_descriptors(desc_q, desc_c, cfg)) < n // 2
    g = guided_matches(T, query, cand, cfg)
    assert np.array_equal(g.query, np.arange(n)) and np.array_equal(g.candidate, np.arange(n))


def test_guided_matching_equals_a_brute_force_window_search():
    """Against a plain loop: a query keypoint's guided match is the lowest-Hamming candidate
    (ties: the lower index) among those within ``guided_window`` of its predicted bearing, at most
    ``max_hamming`` away, kept only when no other query whose window holds that candidate is
    nearer to it (ties: the lower query)."""
    from apps.loop_closure.orb import Features
    from apps.loop_closure.verify import VerifyConfig, guided_matches

    rng = np.random.default_rng(11)
    nq, nc = 120, 150
    T = pose(0.4, 0.2, 0.0, yaw_deg=-70)
    X = rng.normal(size=(nq, 3)) * 5.0
    X[:, 2] = rng.uniform(-0.5, 1.5, nq)
    p = X @ T[:3, :3].T + T[:3, 3]
    u = p / np.linalg.norm(p, axis=1, keepdims=True)
    # candidate bearings: near the predicted ones (some inside the window, some just outside)
    # and at random places
    src = rng.integers(0, nq, 100)                              # candidate k comes from query src[k]
    near = u[src] + rng.normal(size=(100, 3)) * 0.03
    far = rng.normal(size=(nc - 100, 3))
    bc = np.concatenate([near, far])
    bc /= np.linalg.norm(bc, axis=1, keepdims=True)
    desc_q = rng.integers(0, 256, (nq, 32), dtype=np.uint8)
    desc_c = rng.integers(0, 256, (nc, 32), dtype=np.uint8)
    desc_c[:100] = desc_q[src]                                   # its descriptor, 0-64 bits flipped
    desc_c[:100, :8] ^= rng.integers(0, 256, (100, 8), dtype=np.uint8)
    query = Features(np.zeros((nq, 2), np.float32), desc_q, X / np.linalg.norm(X, axis=1, keepdims=True),
                     X, np.ones(nq, np.float32), np.zeros(nq, np.int32))
    cand = Features(np.zeros((nc, 2), np.float32), desc_c, bc, np.zeros((nc, 3)),
                    np.ones(nc, np.float32), np.zeros(nc, np.int32))
    cfg = VerifyConfig(max_hamming=110)
    bits_q, bits_c = np.unpackbits(desc_q, axis=1), np.unpackbits(desc_c, axis=1)
    D = np.array([[int((bq != bc).sum()) for bc in bits_c] for bq in bits_q])
    inside = [[j for j in range(nc) if float(u[i] @ bc[j]) >= np.cos(cfg.guided_window)] for i in range(nq)]
    want = []
    for i in range(nq):
        if not inside[i]:
            continue
        j = min(inside[i], key=lambda jj: (D[i, jj], jj))
        rivals = [k for k in range(nq) if j in inside[k]]
        if D[i, j] <= cfg.max_hamming and min(rivals, key=lambda k: (D[k, j], k)) == i:
            want.append((i, j))
    got = guided_matches(T, query, cand, cfg)
    assert list(zip(got.query.tolist(), got.candidate.tolist())) == want
    assert np.array_equal(got.distance, [D[i, j] for i, j in want])
    assert 10 < len(want) < sum(1 for w in inside if w)        # both outcomes are exercised


def test_sequence_scores_add_the_predecessors_best_neighbour_in_the_candidates_session():
    """s(q, c) + max(s(q-1, c-1), s(q-1, c+1)), worked out by hand: neighbours only within c's
    session and only where q-1 was scored (it saw one keyframe fewer than q)."""
    from apps.loop_closure.database import sequence_scores

    scores = np.array([0.50, 0.40, 0.30, 0.20, 0.10])      # q against keyframes 0..4
    previous = np.array([0.05, 0.60, 0.10, 0.70])          # q-1 against keyframes 0..3
    sessions = np.array([0, 0, 0, 1, 1])
    got = sequence_scores(scores, previous, sessions)
    # c=0: only c+1=1 (0.60); c=1: max(0.05, 0.10); c=2: c-1=1 (0.60), c+1=3 is another session;
    # c=3: c-1=2 is another session, c+1=4 was not scored by q-1; c=4: c-1=3 (0.70)
    assert np.allclose(got, [0.50 + 0.60, 0.40 + 0.10, 0.30 + 0.60, 0.20 + 0.0, 0.10 + 0.70])
    assert np.allclose(sequence_scores(scores, np.zeros(0), sessions), scores)


def test_a_revisit_run_backwards_outranks_a_single_look_alike():
    """Keyframes 0-5 of a drive; the query q and its predecessor q-1 revisit keyframes 3 and 4 in
    the opposite direction (q ~ 3, q-1 ~ 4). Keyframe 1 looks as much like q as keyframe 3 does,
    but its neighbours do not look like q-1: the sequence score ranks 3 first, the single score
    cannot tell them apart."""
    from apps.loop_closure.database import BowDatabase, sequence_scores

    words = [np.arange(30 * i, 30 * i + 30) for i in range(6)]     # disjoint words per place
    w = lambda ids: (np.asarray(ids, np.int64), np.full(len(ids), 1.0 / len(ids), np.float32))
    db = BowDatabase(200)
    for i in range(6):
        db.add(*w(words[i]), stamp=float(i))
    s_q = db.scores(*w(np.r_[words[3][:15], words[1][15:]]))   # q: half of place 3, half of 1
    s_prev = db.scores(*w(words[4][:20]))[:5]                  # q-1 ~ place 4 (it saw 0..4)
    assert abs(s_q[1] - s_q[3]) < 1e-6 and s_q[1] > 0.4
    ranked = sequence_scores(s_q, s_prev, np.zeros(6, int))
    assert np.argmax(ranked) == 3 and ranked[3] > ranked[1] + 0.5
    assert np.argmax(ranked) == 3


def test_percentiles_are_numpys_bit_for_bit():
    """The two-pass order statistics give np.percentile's values exactly (ties, tiny and large
    images, a few valid pixels), and negative values fall back to numpy."""
    from apps.loop_closure.orb import percentiles

    rng = np.random.default_rng(7)
    for trial in range(120):
        n = int(rng.integers(2, 20000))
        x = (rng.random(n) ** rng.uniform(0.3, 3)).astype(np.float32)
        if trial % 3 == 0:
            x = (np.round(x * 20) / 20).astype(np.float32)       # many ties
        valid = rng.random(n) < rng.uniform(0.05, 1.0)
        if valid.sum() < 1:
            continue
        q = (1.0, 99.0) if trial % 2 else (0.0, 37.5, 50.0, 100.0)
        assert np.array_equal(percentiles(x, valid, q), np.percentile(x[valid], q)), trial
    x = rng.normal(size=500).astype(np.float32)
    assert np.array_equal(percentiles(x, x != 0), np.percentile(x[x != 0], [1.0, 99.0]))
    x = np.abs(x)
    x[7] = np.nan                                   # a NaN among non-negative values: numpy's NaN
    assert np.isnan(percentiles(x, x != 0)).all() and np.isnan(np.percentile(x[x != 0], [1.0, 99.0])).all()


def test_contrast_stretch_maps_the_percentiles_to_0_and_255():
    """to_uint8: values at or below the 1st percentile of the valid pixels give 0, at or above
    the 99th give 255, between them floor(255 (v - lo) / (hi - lo)); invalid pixels give 0."""
    from apps.loop_closure.orb import to_uint8

    img = np.linspace(0.0, 1.0, 101, dtype=np.float32).reshape(1, 101)
    valid = np.ones_like(img, bool)
    valid[0, 50] = False
    out = to_uint8(img, valid, clahe=False)
    lo, hi = np.percentile(img[valid], [1.0, 99.0])
    expect = np.floor(255 * np.clip((img.astype(np.float64) - lo) / (hi - lo), 0, 1)).astype(np.uint8)
    expect[~valid] = 0
    assert out[0, 0] == 0 and out[0, 100] == 255 and out[0, 50] == 0
    assert np.array_equal(out, expect)


@pytest.mark.parametrize("window_deg", [3.0, 20.0])
def test_guided_window_search_by_azimuth_misses_no_pair_at_the_seam_or_the_poles(window_deg):
    """The azimuth-sorted scan of the guided matching finds the same pairs as testing every
    pair, for bearings straddling the -pi/pi seam and near the poles (where it scans all)."""
    from apps.loop_closure.hamming import as_words64
    from apps.loop_closure.verify import _guided_kernel

    rng = np.random.default_rng(3)

    def bearings(n):
        az = np.where(rng.random(n) < 0.5, rng.normal(np.pi, 0.05, n), rng.uniform(-np.pi, np.pi, n))
        el = np.where(rng.random(n) < 0.2, rng.uniform(1.45, 1.5707, n), rng.uniform(-0.3, 1.0, n))
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)

    u, bc = bearings(300), bearings(400)
    bc[:300] = u + rng.normal(size=(300, 3)) * np.deg2rad(window_deg) * 0.7   # near, in or out
    bc /= np.linalg.norm(bc, axis=1, keepdims=True)
    dq = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    dc = rng.integers(0, 256, (400, 32), dtype=np.uint8)
    dc[:300] = dq ^ (rng.random((300, 32)) < 0.05) * rng.integers(0, 256, (300, 32), dtype=np.uint8)
    cos_w = float(np.cos(np.deg2rad(window_deg)))
    D = np.array([[int(np.unpackbits(a ^ b).sum()) for b in dc] for a in dq])
    inside = (u @ bc.T) >= cos_w
    Dm = np.where(inside, D, 1 << 30)
    row_j = np.where(inside.any(1), Dm.argmin(1), -1)           # argmin: the lower index on ties
    col_i = Dm.argmin(0)
    want = [i for i in range(300) if row_j[i] >= 0 and D[i, row_j[i]] <= 64 and col_i[row_j[i]] == i]
    idx, j, d = _guided_kernel(u, bc, as_words64(dq), as_words64(dc), cos_w, 64)
    assert idx.tolist() == want and j.tolist() == row_j[want].tolist()
    assert d.tolist() == D[want, row_j[want]].tolist() and len(want) > 20
