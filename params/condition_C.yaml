# Condition C of the paper (Table 1): alpha = 0 deg, V = 8 m/s, sigma_v / sigma_vi = 0.89.
# Single bubbles upstream feeding one large agglomerate from about 22 % to 70 % of chord. Paper-scale twin.
# `cavilib keys` lists every key; `cavilib check params/condition_A.yaml` validates this file.
condition: {name: C, sigma_ratio: 0.89, sigma_vi: 0.66, velocity_m_s: 8.0, alpha_deg: 0.0}
seed: 3
source: twin            # "files" to analyse your own images: then fill in the `images`/`video` keys
compare: [condition_A.yaml, condition_B.yaml]
twin:
  image_size: [1280, 800]
  fast_image_size: [640, 400]
  supersample: 3
  calibration: {n_calibration: 50, n_test: 50}
  laser: {n_frames: 2000, dots_per_frame: 4}
  bubbles: {n_frames: 300}
calibration:
  board: {type: chessboard, inner_corners: [9, 6], square_mm: 5.0}
  # images: {cam1: "/data/tunnel/calib/cam1/*.png", cam2: "/data/tunnel/calib/cam2/*.png"}
  # test_images: {cam1: "...", cam2: "..."}
  split: {calibration_fraction: 0.5, seed: 0}
executor: {kind: process, workers: 2}
