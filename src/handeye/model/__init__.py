"""handeye.model."""
