# Condition A of the paper (Table 1): alpha = 0 deg, V = 8 m/s, sigma_v / sigma_vi = 0.97.
# Close to inception: sparse travelling bubbles. Paper-scale digital twin (§2, §3).
# `cavilib keys` lists every key; `cavilib check params/condition_A.yaml` validates this file.
condition: {name: A, sigma_ratio: 0.97, sigma_vi: 0.66, velocity_m_s: 8.0, alpha_deg: 0.0}
seed: 1
source: twin            # "files" to analyse your own images: then fill in the `images`/`video` keys
compare: [condition_B.yaml, condition_C.yaml]
twin:
  image_size: [1280, 800]
  fast_image_size: [640, 400]
  supersample: 3
  calibration: {n_calibration: 50, n_test: 50}
  laser: {n_frames: 2000, dots_per_frame: 4}
  # 600 stereo frames (0.55 s) and 6000 fast frames: ~600 single bubbles expected (the ci twin,
  # same condition, keeps ~47 of 470 frames that can hold a whole life); stage 05 renders and
  # segments ~0.35 s per 640x400 fast frame: ~20 min on 2 workers
  bubbles: {n_frames: 600, n_fast_frames: 6000}
calibration:
  board: {type: chessboard, inner_corners: [9, 6], square_mm: 5.0}
  # images: {cam1: "/data/tunnel/calib/cam1/*.png", cam2: "/data/tunnel/calib/cam2/*.png"}
  # test_images: {cam1: "...", cam2: "..."}
  split: {calibration_fraction: 0.5, seed: 0}
executor: {kind: process, workers: 2}
