# The cpu recipe collected by the paper's 14 robots (ids 0-13) instead of 4, with the
# closing-in random attempts aimed at objects that a depth image segments
# (`--random-goal objects`) instead of at uniform points. Everything else, the attempt
# counts and the bins (5 objects) included, is the cpu recipe's. Table 1 on a design seed
# (2), on robots held out of training (the evaluation's default), so that report seeds
# judge it afterwards:
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-fleet-aimed.yaml --out DIR
loop:
  robots: 14
  rounds:
    - {attempts: 14000, steps: 3, policy: random, random_approach: 0.5, random_goal: objects}
    - {attempts: 2000, steps: 3, policy: random}
    - {attempts: 500, steps: 5, policy: servo}
    - {attempts: 500, steps: 6, policy: servo}
    - {attempts: 500, steps: 8, policy: servo}
    - {attempts: 500, steps: 10, policy: servo}
evaluation:
  seed: 2
