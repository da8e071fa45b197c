"""An experiment file, checked and expanded: the parameter table, poses, the rules between keys,
the sweep, the `[expect]` and `[report]` tables, and the advice `vsexp plan` prints."""
