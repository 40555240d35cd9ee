"""handeye.rollout: one grasp attempt with any policy (:mod:`.episode`), the success
detector (:mod:`.success`), the :class:`~.policy.Policy` protocol with the random and
ε-greedy policies (:mod:`.policy`), and the Gymnasium environment (:mod:`.env`, which
registers ``handeye/Grasp-v0`` when imported; nothing else here loads Gymnasium)."""
