"""handeye.baselines."""
