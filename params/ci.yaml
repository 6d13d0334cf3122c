# Tiny, fast twin of condition A for CI and for a first look (nbval runs the notebooks on it).
condition: {name: ci, sigma_ratio: 0.97, sigma_vi: 0.66, velocity_m_s: 8.0, alpha_deg: 0.0}
seed: 11
source: twin
compare: [ci_B.yaml, ci_C.yaml]   # Fig. 12 of notebook 04 (run them with `cavilib run params/ci_B.yaml --only 01-04`)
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
