# superlidar simulate: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
duration: 20.0
speed: null
stops: null
stop_seconds: null
mount_height: null
mount_pitch: null
