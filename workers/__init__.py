"""Precompute workers: `bfd worker` claims jobs from the database and computes their blocks on Dask."""
