"""Perception (paper §4): blocks and target shapes from depth and colour images.

  * `depth_detector.DepthBlockDetector` -- wrist-camera depth pipeline (§4.2):
    heightmap, segments, height arrays matched to every orientation of every piece,
    sub-millimetre outline fit, multi-view fusion, tilted views for hidden cubes.
  * `target_shape.detect_target_shape` -- an example assembly -> its cells, with the
    cells no view could see listed.
  * `rgb_detector.RgbBlockDetector` -- ceiling-camera colour pipeline (§4.1), with a
    pluggable `color_segmentation.Segmenter`.
  * `pipeline.survey_blocks` / `survey_target` -- where to look and how views fuse.
  * `sensor_noise` -- simulated depth and colour sensor faults; `render_scene` -- a
    thin rendering fixture for tests and benchmarks; `system.PerceptionSystem` -- the
    LeafSystem for the closed loop.

Everything works in the table frame T (z up, table top z = 0); results are
`results.Detections` / `results.TargetObservation`.
"""
