# Evaluation runs, uncalibrated: MASt3R-SLAM's config/eval_no_calib.yaml evaluates on every second
# frame (dataset.subsample 2), whereas base.yaml, like the reference's base.yaml, takes every frame.
inherit: base.yaml
dataset:
  subsample: 2
# The paper's keyframe graph: MASt3R-SLAM's keyframe rule (a new keyframe whenever the overlap falls),
# loop neighbours free in the window with all their edges, every loop edge kept (docs/fidelity.md).
tracking:
  keyframe_rule: new
local_opt:
  window_loops: free
  max_loop_edges: 0
