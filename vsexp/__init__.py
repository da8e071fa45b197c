"""vsexp: visual servo experiments.

A vectorised IBVS/PBVS engine (chapter 15 of *Robotics, Vision and Control*), declarative TOML
sweeps run in parallel worker processes, and a Parquet result database.
"""

__version__ = "0.1.0"

# Bump when a change alters the numbers the engine produces for a given spec: stored results with
# another engine version are not mixed with new ones.
ENGINE_VERSION = "1"
