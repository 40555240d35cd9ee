"""handeye.train."""
