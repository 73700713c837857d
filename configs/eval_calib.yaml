# Evaluation runs, calibrated: MASt3R-SLAM's config/eval_calib.yaml (calib.yaml, every second frame).
inherit: calib.yaml
