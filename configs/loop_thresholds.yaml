# The published thresholds (ISC, Scan Context, IRIS) and ours' verification gate (25 inliers):
# placeholders until `python -m evaluation.loop_thresholds` writes the ones chosen on val drives.
thresholds:
  isc: 0.91
  sc: 0.87
  iris: 0.62
  ours_model: 25
  ours_ip_basic: 25
  ours_pncnn: 25
  ours_none: 25
