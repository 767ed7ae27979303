# superlidar loops: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
# detect.thresholds: from configs/loop_thresholds.yaml, chosen on val drives by
# python -m evaluation.loop_thresholds (the command in its header)
keyframes:
  distance: 1.0
  angle_deg: 20.0
  sweeps: 5
  densifier: auto
  weights: null
  thumbnail_stride: 2
  cloud_stride: 1
  icp_voxel: 0.2
  fov_up_deg: 52.0
  fov_down_deg: -7.0
  level_deg: 5.0
detect:
  exclusion_s: 30.0
  min_bow_score: 0.015
  top_k: 10
  verify_k: 10
  verify_threads: 2
  sequence: true
  thresholds:
    ours_model: 37.0
    ours_ip_basic: 34.0
    ours_none: 26.0
    isc: 0.9611601233482361
    iris: 0.5323758126504077
    sc: 0.30319865544637037
  cross_session_only: false
  continuation: true
  check:
    icp_max_rmse: 0.2
    icp_min_fraction: 0.5
    icp_gates: [2.0, 1.0, 0.5, 0.3]
    icp_points: 3000
    pnp_icp_max_t: 1.0
    pnp_icp_max_deg: 5.0
    pnp_icp_same_session: false
    drift_t0: 1.0
    drift_rate: 0.05
    drift_r0: 5.0
    drift_rate_deg: 0.5
    max_translation: 3.0
    min_cross_support: 1
    enabled: true
  check_all: true
verify:
  query_features: 0
  ratio: 0.85
  cross_check: true
  max_hamming: 64
  inlier_angle: 0.025
  yaw_window: 0.2617993877991494
  min_yaw_support: 20
  max_sample_angle: 1.3089969389957472
  iterations: 1536
  hopeless_after: 320
  hopeless_inliers: 5
  confidence: 0.999
  min_matches: 15
  min_inliers: 25
  min_inlier_ratio: 0.15
  refine_iterations: 8
  guided: true
  guided_min_seed: 6
  guided_window: 0.05
  guided_rounds: 2
  min_sigma_angle: 0.002
  seed: 0
sessions:
  outlier_chi2: 22.46
  rounds: 3
  map_voxel: 0.2
  show_loop: -1
