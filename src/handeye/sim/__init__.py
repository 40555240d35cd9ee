"""handeye.sim: the simulated grasping cell (PyBullet), its variation, objects, contact
sheet and Gymnasium environment. Importing it registers ``handeye/Grasp-v0``."""

import gymnasium

from handeye.sim.env import ENV_ID

if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="handeye.sim.env:GraspEnv")
