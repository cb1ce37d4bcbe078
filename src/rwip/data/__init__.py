"""Trajectory storage (Parquet shards), filtering, train/test split, sequence windows."""
