# cpu-fleet-aimed.yaml with the success head reading I_t's patch beside I_0's
# (`model.patch_images: both`), in every fit of the loop. Its random rounds (the first two)
# do not depend on the network: with the same seeds they are those of cpu-fleet-aimed.yaml,
# so linking that run's r0-*/r1-* shards into OUT/loop/data first lets the loop skip them.
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-fleet-aimed-it.yaml --out OUT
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
evaluation:
  seed: 2
