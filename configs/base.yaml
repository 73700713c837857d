# MASt3R-SLAM defaults (spec §14), uncalibrated mode. Mirrors gtsam_mamd.config.Config.
use_calib: false
# SE(3) tracking and unit-scale keyframes; null: when the prior is metric (rgbd)
fix_scale: null

dataset:
  subsample: 1
  max_frames: null
  img_size: 512
  img_downsample: 1
  center_principle_point: true

matching:
  max_iter: 10
  lambda_init: 1.0e-8
  convergence_thresh: 1.0e-6
  dist_thresh: 0.1
  radius: 3
  dilation_max: 5

tracking:
  min_match_frac: 0.05
  max_iters: 50
  C_conf: 0.0
  Q_conf: 1.5
  rel_error: 1.0e-3
  delta_norm: 1.0e-3
  huber: 1.345
  match_frac_thresh: 0.333
  sigma_ray: 0.003
  sigma_dist: 10.0
  sigma_pixel: 1.0
  sigma_depth: 10.0
  pixel_border: -10
  depth_eps: 1.0e-6
  filtering_mode: weighted_pointmap
  reassoc_iters: 4

local_opt:
  pin: 1
  C_conf: 0.0
  Q_conf: 1.5
  min_match_frac: 0.1
  max_iters: 10
  sigma_ray: 0.003
  sigma_dist: 10.0
  sigma_pixel: 1.0
  sigma_depth: 10.0
  huber: 1.345
  delta_norm: 1.0e-8
  pixel_border: -10
  depth_eps: 1.0e-6
  pixel_stride: 1
  window: 12  # windowed solve: last W keyframes and their loop neighbours free (0: whole graph)
  full_every: 25  # whole graph every M keyframes and at the end

retrieval:
  k: 3
  # minimum selective-kernel score in [0, 1] (retrieval/scoring.py); null: the prior's own
  # (PointmapPrior.retrieval_min_score: 0.1 for encoder tokens, 0.2 for the rgbd prior's RootSIFT,
  # from bench/retrieval.py). MASt3R-SLAM's ASMK threshold 5e-3 would admit every keyframe here.
  min_thresh: null

reloc:
  min_match_frac: 0.3
  strict: true

# The server's global fusion (gtsam-mamd fuse); see gtsam_mamd.config.ServerConfig.
server:
  k_intra: 3
  k_inter: 3
  min_score: null  # null: the prior's retrieval threshold, as the agents use
  intra_exclude: 2
  min_match_frac: 0.1
  use_agent_edges: true
  batch: 8
  align_points: 300
  align_inlier_rel: 0.05
  align_iterations: 300
  align_min_inliers: 0.3
  align_hypotheses: 3  # per agent pair, chosen jointly (PCM-style); 1: one RANSAC consensus per pair
  robust_iters: 4
  min_inlier_frac: 0.3
  mad_k: 3.0
  max_iters: 20
  map_conf: 1.5
  map_stride: 1
  color_by_agent: false
  max_submap_keyframes: 100000  # untrusted submaps: more keyframes are refused
  max_payload_bytes: 2147483648  # untrusted submaps: larger payload files (or npz members) are refused
