# superlidar train densifier: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
data: []
val_data: []
arch: ours
mode: pano
width: null
afm: true
dcm: true
passthrough: false
prefill: []
augment: true
augment_off: []
augment_scale: 1.0
sweeps: 5
steps: null
minutes: null
stop_at: null
batch: 2
crop: []
workers: 0
lr: 0.001
w_depth: 1.0
w_comp: 1.0
intensity_loss: l1
w_empty: 0.0
w_conf: 1.0
ckpt_every: 100
keep_every: 0
val_samples: 12
selfsup:
  hide: 0.2
  keyframe_stride: 10
  pair_gap: [1.0, 8.0]
  w_consist: 1.0
  w_anchor: 1.0
  crop_width: 384
  val_every: 10
