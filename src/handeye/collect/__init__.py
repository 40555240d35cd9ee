"""handeye.collect: the fleet of simulated robots that collects datasets (:mod:`.fleet`),
each robot running the rollout (:func:`handeye.rollout.episode.run_attempt`)."""

from handeye.collect.fleet import (
    AttemptSummary,
    CollectConfig,
    CollectError,
    CollectSummary,
    attempt_seed,
    collect,
    collect_config,
    episode_id,
)

__all__ = [
    "AttemptSummary",
    "CollectConfig",
    "CollectError",
    "CollectSummary",
    "attempt_seed",
    "collect",
    "collect_config",
    "episode_id",
]
