"""handeye.collect."""
