# Tiny, fast twin of condition B (sigma_v/sigma_vi = 0.93) for the ci comparison of Fig. 12 (notebook 04).
condition: {name: ci_B, sigma_ratio: 0.93, sigma_vi: 0.66, velocity_m_s: 8.0, alpha_deg: 0.0}
seed: 12
source: twin
twin:
  image_size: [640, 400]
  fast_image_size: [320, 200]
  supersample: 2
  calibration: {n_calibration: 14, n_test: 8}
  dewarp: {n_fit: 2, n_test: 2, n_stereo_test: 6}
  laser: {n_frames: 150, dots_per_frame: 5}
  bubbles: {n_frames: 60}
calibration:
  board: {type: chessboard, inner_corners: [9, 6], square_mm: 5.0}
  models: [1, 2, 3, 4, 5, 6, 7, 8]
foil:
  surface: {dx_mm: 0.4, dy_mm: 0.4}
executor: {kind: serial}
