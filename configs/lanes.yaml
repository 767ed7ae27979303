# superlidar lanes: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
frames: 5
fusion:
  fuse: auto
  steady: 12
  vertical: 15
stride: 1
max_frames: null
prefetch: true
detect:
  source: null
  conf: null
  nms: 55.0
  far_end: 1.5
  refine: true
  visibility: true
