"""Estimation: from stored plots to per-radar biases and clock offsets.

The stages, in the order a run calls them:

* ``model``: the radar network and the bias model (measured = true + bias),
  exact WGS84 geometry of a corrected plot;
* ``align``: fragments (SQL windows) aligned by the principal axis of the
  pooled plots; entry point :func:`pipeline.estimate.align.align`;
  ``lines`` holds its geometry (frames, own lines, mean lines, cross-track
  coordinates) as plain numpy;
* ``noise``: each radar's plot noise, fitted from the alignment residuals;
* ``solve``: the bias increment from the fragments' cross-track offsets
  (robust GLS, or the paper's D^2-weighted estimator); entry point
  :func:`pipeline.estimate.solve.solve_increment`, on the estimator interface
  of ``solve_base`` with its variants ``solve_robust`` and ``solve_paper``,
  and the verdicts of ``observability``;
* ``timing``: clock offsets from along-track matching; entry point
  :func:`pipeline.estimate.timing.clock_offsets`.

:func:`pipeline.calibration.calibrate` iterates align -> solve until the increment is
negligible, then calls ``timing``.
"""
