"""The ``rgbd`` prior: pointmaps from a depth sensor instead of a network.

For RGB-D data the frame's own measured depth replaces MASt3R's pointmaps, with no network:

- ``X_ii`` is the back-projection of frame i's depth by its (network-resolution) camera;
- ``X_ji`` is frame j's back-projected depth moved into camera i by the relative pose ``T_ij``
  (``p_i = T_ij p_j``). The tracker passes its current guess and re-calls :meth:`RGBDPrior.pair`
  after every pose update, so the dense matches are re-associated as in projective ICP;
- without a guess (loop edges, relocalisation, the server's inter-agent edges) the pair is first
  registered with SIFT features matched across the two images and a RANSAC SE(3) alignment of
  their measured 3D points (:func:`factors.align.ransac_umeyama`; SE(3) because depth is metric).
  When registration fails, the prediction is flagged by minimal confidences so that it matches
  nothing (every match confidence stays below ``Q_conf``), never by an exception.

**Why SIFT rather than ORB.** SIFT's difference-of-Gaussian keypoints are localised to sub-pixel
accuracy in scale space, which is what the 3D-3D alignment needs (ORB's FAST corners are integer
pixels on a 1.2x pyramid); they hold up on the soft, JPEG-compressed colour of real RGB-D sensors;
and their 128-d float descriptors (as RootSIFT) feed the cosine-kernel retrieval index directly,
where unpacked ORB bits are far less discriminative. SIFT costs about 0.1 s per 512x336 image on one
CPU core, paid once per *encoded* frame (keyframes, relocalisation probes): tracking with a pose
guess never computes features.

**Depth-noise model and confidences.** A valid depth z (metres, ``min_depth < z < max_depth``) has
the axial noise of structured-light / time-of-flight sensors, ``sigma_z(z) = a + b z^2``
(``a = 1 mm``, ``b = 2 mm/m^2``: 3 mm at 1 m, 19 mm at 3 m). The confidences are scaled like
MASt3R's (``C >= 1``; matches need ``Q > Q_conf = 1.5``, the PLY export ``C > 1.5``):

- valid pixels: ``C = Q = C_floor + (C_max - C_floor) a / sigma_z(z)``, from ``C_max = 10`` near the
  sensor down towards ``C_floor = 3`` at range, always well above the thresholds;
- depth discontinuities (the depth range over the valid 3x3 neighbours exceeds ``edge_rel z``),
  where depth mixes foreground and background: ``C = C_edge = 1.2``, ``Q = Q_edge = 0.2``;
- invalid pixels (0, NaN, out of range): ``C = 1``, ``Q = Q_invalid = 0.1``, the point placed
  :data:`FAR_DEPTH` along its ray so that no NaN or inf ever leaves the prior.

Modules: :mod:`.depth` (the depth view and its confidences), :mod:`.measured` (a frame's measurements,
made once per frame), :mod:`.registration` (SIFT features and the RANSAC registration),
:mod:`.odometry` (the dense alignment and the consistency score) and :mod:`.prior`
(:class:`RGBDPrior`, which chooses among the pose hypotheses and predicts the pairs).

A match's confidence is the geometric mean ``sqrt(Q_a Q_b)`` of its two pixels, so
``Q_edge C_max < Q_conf^2`` guarantees that no match touching an edge or a hole is ever used.
"""

from gtsam_mamd.config import FAR_DEPTH, DenseAlignParams, DepthNoise, RegistrationParams
from gtsam_mamd.prior.rgbd.depth import DESC_PERIOD, DepthView, projective_descriptors
from gtsam_mamd.prior.rgbd.prior import RGBDPrior
from gtsam_mamd.prior.rgbd.registration import (ENCODING_ARRAYS, SIFT_DIM, Registration, mutual_ratio_matches,
                                                root_sift)

__all__ = ["DESC_PERIOD", "ENCODING_ARRAYS", "FAR_DEPTH", "SIFT_DIM", "DenseAlignParams", "DepthNoise", "DepthView",
           "RGBDPrior", "Registration", "RegistrationParams", "mutual_ratio_matches", "projective_descriptors",
           "root_sift"]
