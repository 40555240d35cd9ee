"""handeye.collect: one grasp attempt (:mod:`.episode`), success detection
(:mod:`.success`) and the fleet of simulated robots that collects datasets (:mod:`.fleet`)."""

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
