# superlidar train lanes: the defaults of its config. --config FILE reads a file like
# this one (which may set only some keys); --set KEY=VALUE changes one key.
# Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'
backbone: resnet34
topk_anchors: 1000
minutes: 20.0
steps: null
pretrain_share: 0.35
pretrain_source: dense
finetune_source: densified
batch: 8
lr: 0.0003
warmup: 0
ema: 0.0
val_every: 150
val_limit: 150
train_limit: null
augment: true
