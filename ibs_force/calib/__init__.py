"""ibs-force calib: camera calibration from chessboard views -> the camera file the
estimator reads (physics notes §6). Builds on ``estimator`` (and ``render`` for synthetic
board views)."""
