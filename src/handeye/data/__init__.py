"""Grasp-attempt records, Parquet shards, and the training Dataset."""
