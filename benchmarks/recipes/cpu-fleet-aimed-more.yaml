# cpu-fleet-aimed.yaml with six more servo rounds of 1,000 attempts each (T = 10): 24,000
# attempts, 8,000 of them the servo's own, where the shipped recipe has 18,000 and 2,000.
# Whether more of the servo's own attempts make the servo better on robots it never saw.
# Its first six rounds are cpu-fleet-aimed's (the same seeds: a run of that recipe's shards
# and round models can be linked in, and the loop skips them). Table 1 on a design seed (2),
# on robots held out of training:
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-fleet-aimed-more.yaml --out DIR
loop:
  robots: 14
  rounds:
    - {attempts: 14000, steps: 3, policy: random, random_approach: 0.5, random_goal: objects}
    - {attempts: 2000, steps: 3, policy: random}
    - {attempts: 500, steps: 5, policy: servo}
    - {attempts: 500, steps: 6, policy: servo}
    - {attempts: 500, steps: 8, policy: servo}
    - {attempts: 500, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
    - {attempts: 1000, steps: 10, policy: servo}
evaluation:
  seed: 2
