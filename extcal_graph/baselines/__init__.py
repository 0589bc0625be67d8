"""Baselines the joint graph is measured against (docs/benchmarks.md).

- legacy: the seed's per-camera method (PnP on the latest frame, then a bounded L-BFGS-B fit of
  the pose to plain squared depth residuals) and the variants between it and the graph
  (robust loss, confidence weighting, best frame).
- opencv_multiview: OpenCV's calibrateMultiview on the same detections, intrinsics fixed.
- crlb: the Cramer-Rao lower bound of a camera pose under the measurement model, and the
  normalised estimation error squared (NEES) of an estimate with its covariance.
"""
