# Worked example: notebook 05 on ONE real high-speed video, no stereo rig, no calibration.
# ../shared/data/cavitation_video_hssa1002/ (TU Darmstadt, MIT licence): 50 frames, 1024x768,
# 16-bit TIFF, 18 000 fps, attached sheet + shed cloud cavitation on a hydrofoil at 12 deg,
# sigma = 2.2, Re = 8e5; the raw flow runs right to left.
#   cavilib run params/example_hssa1002.yaml --only 05
# Paths are relative to this file (params/), so ../../shared/data is the repository's sibling.
condition: {name: hssa1002, alpha_deg: 12.0}
source: files
bubbles:
  video: ../../shared/data/cavitation_video_hssa1002/*.tif
  fps: 18000
  orientation: rot180            # flow left to right, leading edge on the left
  # edges.csv, row hssa1002 (columns / rows in the rotated frame): x/c = (x - 40) / (603 - 40).
  # mm_per_px would follow from foil.chord_mm / 563 px, but the chord is not given with the
  # data; the default foil.chord_mm (200 mm, the paper's foil) would make the mm numbers
  # guesses, so areas stay in px2 here (mm_from_chord: false): give `mm_per_px` if you know it.
  scale: {leading_edge_px: 40, trailing_edge_px: 603, mm_from_chord: false}
  segment:
    # the learned segmenter (cavilib/models/cavitation_unet.onnx, trained on 267 labelled
    # frames of the same campaign: validation IoU 0.857); the classical one needs a
    # bubble-free reference, which this video does not have (see docs/example_hssa1002.md)
    method: unet
    roi: [40, 238, 603, 572]     # the foil between its edges (edges.csv: upper 238, lower 572);
                                 # blacked out outside, like the training frames
    min_area_px: 200             # structures, not specks [px]
  tracking:
    search_range_px: 60          # clouds move ~10-30 px per frame at 18 kfps
    memory: 2
    min_length: 5
  min_samples: 5
  max_start_x_c: 1.0             # sheet/cloud structures are not bubbles born at the leading edge
executor: {kind: serial}
