"""handeye.evaluate."""
