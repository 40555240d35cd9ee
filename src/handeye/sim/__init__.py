"""handeye.sim."""
