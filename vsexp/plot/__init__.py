"""Drawing primitives (image planes, feature paths, frusta, flow arrows) on plain matplotlib
axes, shared by the analyses' figures and the report's."""
