# superlidar dataset build: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
scenes: []
seed: 0
world: null
stops_per_scene: 3
sweeps_gt: 500
sweeps_raw: 20
motion_seqs: 2
motion_speeds: [0.7, 1.5]
motion_sweeps: 15
fused_sweeps: 5
views_pitch_deg: 0.0
day_fraction: 0.5
compress: true
still: [0.05, 0.5, 5.0]
