"""ibs-force render: the synthetic world (target meshes, poses, off-screen images,
mesh truth). Builds on ``estimator``."""
