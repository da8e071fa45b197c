"""What every layer speaks: errors, plain values, the declaration of a setting, and the one
declaration of the metrics and statuses an episode ends with. Nothing here imports vsexp."""
