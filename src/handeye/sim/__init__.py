"""handeye.sim: the simulated grasping cell (PyBullet), its variation, objects and camera
contact sheet. The Gymnasium environment around a cell is :mod:`handeye.rollout.env`."""
