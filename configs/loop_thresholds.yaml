# The loop detectors' acceptance thresholds (a loop: score >= threshold), chosen on val
# drives, the same rule for every method (evaluation/loop_thresholds.py): the lowest
# threshold with pooled precision >= 99%, else the max-F1 one.
# Written by: python -m evaluation.loop_thresholds --seeds 2 --work WORK --set envs=[garden] --set speeds=[0.73] --set sources=[model,ip_basic,none]
thresholds:
  ours_model: 37.0
  ours_ip_basic: 34.0
  ours_none: 26.0
  isc: 0.9611601233482361
  iris: 0.5323758126504077
  sc: 0.30319865544637037
val:
  ours_model:
    threshold: 37.0
    rule: precision
    precision: 1.0
    recall: 0.9904761904761905
    tp: 104
    fp: 0
  ours_ip_basic:
    threshold: 34.0
    rule: precision
    precision: 1.0
    recall: 0.9809523809523809
    tp: 103
    fp: 0
  ours_none:
    threshold: 26.0
    rule: precision
    precision: 1.0
    recall: 0.10476190476190476
    tp: 11
    fp: 0
  isc:
    threshold: 0.9611601233482361
    rule: precision
    precision: 1.0
    recall: 0.9809523809523809
    tp: 103
    fp: 0
  iris:
    threshold: 0.5323758126504077
    rule: precision
    precision: 1.0
    recall: 1.0
    tp: 105
    fp: 0
  sc:
    threshold: 0.30319865544637037
    rule: precision
    precision: 1.0
    recall: 0.9619047619047619
    tp: 101
    fp: 0
drives:
  seeds:
  - 2
  runs:
  - garden 0.73 day
  - garden 0.73 day-night
  - garden 0.73 night
