# MASt3R-SLAM's defaults (its config/base.yaml; deviations in docs/fidelity.md), uncalibrated mode.
# Mirrors gtsam_mamd.config.Config.
use_calib: false
# SE(3) tracking and unit-scale keyframes; null: when the prior is metric (rgbd)
fix_scale: null

# The pointmap prior; see gtsam_mamd.config.PriorConfig (--prior, --checkpoint, --device, --seed set these).
prior:
  name: mast3r
  checkpoint: null  # null: $MAST3R_CHECKPOINT
  # MASt3R's retrieval model for retrieval.method asmk; null: $MAST3R_RETRIEVAL_CHECKPOINT, else none
  retrieval_checkpoint: null
  device: null  # null: cuda if available, else cpu
  precision: auto  # MASt3R autocast: auto (fp16 on CUDA, fp32 on CPU), fp32, fp16, bf16
  retrieval_tokens: 300
  batch_size: 4
  seed: 0
  rgbd:
    # depth noise sigma_z = a + b z^2 and confidences; checked against tracking.Q_conf and local_opt.Q_conf
    noise:
      a: 0.001
      b: 0.002
      min_depth: 0.1
      max_depth: 10.0
      edge_rel: 0.05
      C_floor: 3.0
      C_max: 10.0
      C_edge: 1.2
      Q_edge: 0.2
      Q_invalid: 0.1
    registration:
      max_features: 1000
      contrast_threshold: 0.01
      retrieval_tokens: 500
      ratio: 0.8
      inlier_rel: 0.02
      iterations: 500
      min_inliers: 12
      min_spread: 0.05
    dense:
      iterations: [20, 10, 5]
      depth_diff_max: 0.07
      min_overlap: 0.2
      consistency_rel: 0.02
      consistency_gray: 0.1
      good_consistency: 0.6
      min_consistency: 0.1
      refined_margin: 0.03
  simulated:
    depth_noise: 0.003
    scale_sigma: 0.03
    outlier_frac: 0.02
    desc_dim: 24
    desc_length: 0.03
    desc_noise: 0.1
    retrieval_dim: 64
    retrieval_length: 0.5

dataset:
  subsample: 1
  max_frames: null
  img_size: 512
  center_principle_point: true
  square_ok: null  # square images: true keeps them square, false crops to 4:3; null: the sequence's (Aria square)
  resize: crop  # crop: aspect ratio kept (MASt3R-SLAM); stretch: img_size x img_size (the paper's ReplicaMultiagent)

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
  stop_cost: irls  # irls (MASt3R-SLAM's 1/2 sum w r^2) | robust (sum rho(r))
  huber: 1.345
  match_frac_thresh: 0.333
  sigma_ray: 0.003
  sigma_dist: 10.0
  sigma_pixel: 1.0
  sigma_depth: 10.0
  pixel_border: -10
  depth_eps: 1.0e-6
  filtering_mode: weighted_pointmap
  filtering_score: median  # median | mean (best_score mode only)
  reassoc_iters: 1  # rgbd: later rounds re-align the pair and end at the same pose (docs/benchmarks.md)
  keyframe_rule: new  # new (MASt3R-SLAM: always a new keyframe) | reuse (first a nearby existing one)
  reuse_radius: 1.5  # reuse: candidates within this many times max(distance to the reference, median spacing) ...
  reuse_angle: 45.0  # ... and this many degrees of viewing direction ...
  reuse_tries: 3  # ... at most this many, nearest first
  reuse_overlap: 0.4  # reuse: the overlap an existing keyframe needs to become the reference (>= match_frac_thresh)
  reuse_solve_every: 10  # reuse: solve the whole graph after every this many switches without a loop edge (0: never)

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
  solver: lm  # lm (Levenberg-Marquardt, GTSAM's rules) | gn (undamped Gauss-Newton, MASt3R-SLAM)
  delta_norm: 1.0e-8  # stop once a step's norm is below this (both solvers)
  pixel_border: -10
  depth_eps: 1.0e-6
  pixel_stride: 1
  window: 6  # windowed solve: last W keyframes and their loop neighbours free (0: whole graph)
  full_every: 25  # whole graph every M keyframes and at the end
  window_loops: free  # loop neighbours outside the window: free (with all their edges) | fixed (only their edges into it)
  max_loop_edges: 0  # most loop edges a keyframe keeps, strongest first (0: all)

retrieval:
  k: 3
  # minimum score on the method's scale; null: the method's default. asmk: 5e-3 (MASt3R-SLAM's).
  # trainingfree-fallback: selective-kernel score in [0, 1] (retrieval/scoring.py), the prior's own
  # (PointmapPrior.retrieval_min_score: 0.1 for encoder tokens, 0.2 for the rgbd prior's RootSIFT,
  # from bench/retrieval.py); ASMK's 5e-3 would admit every keyframe there.
  min_thresh: null
  # asmk | trainingfree-fallback; null: asmk when a retrieval checkpoint is given
  # (--retrieval-checkpoint or $MAST3R_RETRIEVAL_CHECKPOINT), else trainingfree-fallback
  method: null
  # true: the predecessor never takes one of the k retrieval slots (the old rule)
  exclude_predecessor: false
  # every retrieval.KeyframeIndex (agents and server)
  index:
    proj_dim: 128
    max_tokens: 256
    shortlist: 32
    alpha: 3.0
    seed: 0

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
  edge_workers: 1  # processes decoding + matching candidates (1: serial, 0: one per core)
  edge_ray: null  # Ray address for the edge tasks instead (auto, local)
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
  memory_budget: null  # MB (10^6 bytes) of decoded keyframe payloads held in memory; null or 0: unbounded

kernels:
  backend: auto  # auto: compiled CPU kernels (numba, the `fast` extra) when installed; torch: always torch
