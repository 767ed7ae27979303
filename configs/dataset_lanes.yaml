# superlidar dataset lanes: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
train: 1300
val: 300
test: 200
seed: 0
frames_per_street: 30
stride: 3
fused_sweeps: 5
speed: [1.0, 3.5]
mount_height: 1.7
mount_pitch_deg: 15.0
min_lanes: 1
compress: true
fuse: imu
steady: 12
vertical: 15
world: null
