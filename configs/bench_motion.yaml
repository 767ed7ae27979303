# superlidar bench motion: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
methods: [sparse, ip_fast, ours_noaug, ours]
mode: pano
split: test
limit: null
seed_scenes: null
seed_sweeps_gt: 500
speeds: [0.7, 1.5]
fusion: stored
