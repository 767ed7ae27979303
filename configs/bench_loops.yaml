# superlidar bench loops: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
# detect.thresholds: from configs/loop_thresholds.yaml, chosen on val drives by
# python -m evaluation.loop_thresholds (the command in its header)
envs: [atrium, garden, plaza]
speeds: [0.73, 1.52]
conditions: [day, night, day-night]
methods: [ours, isc, iris, sc]
route: back
duration: 90.0
long:
  offset: 0.6
  turn_radius: 2.0
  lateral_accel: 1.5
  corner_sigma: 0.8
  vibration_m: 0.002
  vibration_deg: 0.2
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
sources: null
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
