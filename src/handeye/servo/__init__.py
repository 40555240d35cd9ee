"""handeye.servo."""
