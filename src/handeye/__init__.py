"""handeye: learning hand-eye coordination for robotic grasping (Levine et al., ICML 2016)."""

__version__ = "0.1.0"
