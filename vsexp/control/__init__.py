"""Control laws: IBVS velocity from stacked features, PBVS from estimated pose, depth handling."""
