# superlidar bench lanes: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
scenarios: [day, night, curved, multi-lane]
duration: 6.0
speed: 1.5
mount_height: 1.7
mount_pitch: 15.0
sources: [ours, ip_basic, sparse]
fusion:
  fuse: imu
  steady: 12
  vertical: 15
detect:
  source: null
  conf: null
  nms: 55.0
  far_end: 1.5
  refine: true
  visibility: true
