"""The result database: Parquet parts under a manifest per experiment (`store`), SQL over them
(`query`), and the per-group summary of stored runs (`summary`)."""
