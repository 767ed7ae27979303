# superlidar train vocabulary: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
k: 10
depth: 3
per_scene: 12
scene_seeds: 0
conditions: [night]
densifier: auto
max_descriptors: 200000
