# superlidar bench real: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
methods: [ip_fast, ip_multi, ours]
mode: pano
limit: null
files: [livox_detection_frame/test_data.csv, g3reg_livox_horizon_pair/source.pcd, g3reg_livox_horizon_pair/target.pcd,
  catchmentsci_mid40/test.laz]
hide: 0.2
max_range: 100.0
