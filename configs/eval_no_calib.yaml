# Evaluation runs, uncalibrated: MASt3R-SLAM's config/eval_no_calib.yaml evaluates on every second
# frame (dataset.subsample 2), whereas base.yaml, like the reference's base.yaml, takes every frame.
inherit: base.yaml
dataset:
  subsample: 2
