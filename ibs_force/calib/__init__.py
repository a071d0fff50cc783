"""ibs-force calib: camera calibration from board views -> the camera file the estimator
reads (physics notes §6). Builds on ``estimator`` (and ``render`` for synthetic board views).

Modules: ``board`` (board geometry, synthetic views), ``corners`` (a board's points in a
view, sub-pixel refinement), ``fit`` (OpenCV's camera fit, projection, covariance),
``selection`` (outlier views, model and refinement by held-out error), ``calibrate``
(``calibrate_images`` -> ``Calibration``), ``plot`` (the residuals figure).
"""
