"""Command-line plugins loaded by `vsexp.cli` only when they run (`report`, `plot`), so that
`vsexp --help` does not import matplotlib."""
