"""The numbers under everything: SE(3), the central camera, target point sets, random streams,
and the compiled kernels and batched linear algebra the features and the engine share."""
