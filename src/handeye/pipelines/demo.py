"""The built-in demonstration: a few simulated robots make random grasp attempts.

Writes a small dataset, the robots' camera contact sheet (the paper's Fig. 7) and a grid
of the attempts, and prints the dataset summary. Runs in about a minute on 2 CPU cores.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handeye.data.inspect import dataset_info, print_info, show_grid
from handeye.data.shards import ShardWriter
from handeye.progress import track
from handeye.rollout.episode import AttemptConfig, run_attempt
from handeye.rollout.policy import RandomPolicy
from handeye.sim.cell import SimCell
from handeye.sim.config import CellConfig
from handeye.sim.sheet import write_contact_sheet


def run_demo(
    out: str | Path, robots: int = 4, attempts: int = 4, steps: int = 3
) -> dict[str, object]:
    """Random grasp attempts on ``robots`` robots; returns the dataset summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cell_config = CellConfig()
    attempt_config = AttemptConfig(steps=steps)
    config = {
        "demo": {"robots": robots, "attempts": attempts},
        "cell": cell_config.model_dump(mode="json"),
        "attempt": attempt_config.model_dump(mode="json"),
    }
    data = out / "data"
    jobs = [(r, a) for r in range(robots) for a in range(attempts)]
    cells: dict[int, SimCell] = {}
    with ShardWriter(data, config, prefix="demo", records_per_shard=attempts) as writer:
        for robot_id, attempt in track(jobs, description="random grasp attempts"):
            cell = cells.get(robot_id) or cells.setdefault(robot_id, SimCell(robot_id, cell_config))
            seed = int(np.random.SeedSequence([robot_id, attempt]).generate_state(1)[0])
            objects = cell.object_names()
            attempt_result = run_attempt(
                cell,
                RandomPolicy(),
                np.random.default_rng(seed),
                attempt_config,
                cell.held_object,
                cell,
            )
            writer.write(
                attempt_result.record(
                    episode_id=f"demo-robot{robot_id:03d}-{attempt:06d}",
                    robot_id=robot_id,
                    attempt=attempt,
                    round=0,
                    seed=seed,
                    policy="random",
                    objects=objects,
                    variation=cell.variation.to_dict(),
                    extra=cell.calibration().to_extra(),
                )
            )
            cell.maintain()
    for cell in cells.values():
        cell.close()
    sheet = write_contact_sheet(max(robots, 4), out / "cameras.png")
    grid = show_grid(data, out / "attempts.png", attempts=min(8, len(jobs)))
    info = dataset_info(data)
    print_info(info)
    print(f"wrote {data}/, {sheet} and {grid}")
    return info
