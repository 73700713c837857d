# Evaluation runs, calibrated: MASt3R-SLAM's config/eval_calib.yaml (calib.yaml, every second frame).
inherit: calib.yaml
# The paper's keyframe graph: MASt3R-SLAM's keyframe rule (a new keyframe whenever the overlap falls),
# loop neighbours free in the window with all their edges, every loop edge kept (docs/fidelity.md).
tracking:
  keyframe_rule: new
local_opt:
  window_loops: free
  max_loop_edges: 0
