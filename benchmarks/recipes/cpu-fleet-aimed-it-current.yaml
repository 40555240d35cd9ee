# cpu-fleet-aimed-it.yaml with the dense readout's distances measured to the objects as
# each sample's I_t shows them (`train.dense_frame: current`), so that the tie-break aims
# at where the objects are after the arm's own moves, not where they lay in I_0. Its random
# rounds are those of cpu-fleet-aimed.yaml (the same seeds; see cpu-fleet-aimed-it.yaml).
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-fleet-aimed-it-current.yaml --out OUT
loop:
  robots: 14
  rounds:
    - {attempts: 14000, steps: 3, policy: random, random_approach: 0.5, random_goal: objects}
    - {attempts: 2000, steps: 3, policy: random}
    - {attempts: 500, steps: 5, policy: servo}
    - {attempts: 500, steps: 6, policy: servo}
    - {attempts: 500, steps: 8, policy: servo}
    - {attempts: 500, steps: 10, policy: servo}
  train:
    model:
      patch_images: both
    dense_frame: current
evaluation:
  seed: 2
