"""Running experiments: assembly of engine inputs from an episode table, the notebook API
(`servo`), chunks in worker processes (`batch`, `pool`), the runner with its progress and
Ctrl-C handling, and storing an analysis's table (`study`)."""
