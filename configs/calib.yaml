# Calibrated mode (MASt3R-SLAM's config/calib.yaml): undistorted images, pixel + log-depth residuals, subsample 2.
inherit: base.yaml
use_calib: true
dataset:
  subsample: 2
