# The cpu recipe at a quarter of its size (4,500 attempts, every round's share kept),
# with 5 objects per collection bin; Table 1 on a design seed (0), on the training
# robots (0-3): a design question, not a headline. A question about the recipe at a cost one session can pay:
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-quarter-5.yaml --out DIR
loop:
  rounds:
    - {attempts: 3500, steps: 3, policy: random, random_approach: 0.5}
    - {attempts: 500, steps: 3, policy: random}
    - {attempts: 125, steps: 5, policy: servo}
    - {attempts: 125, steps: 6, policy: servo}
    - {attempts: 125, steps: 8, policy: servo}
    - {attempts: 125, steps: 10, policy: servo}
  cell:
    objects:
      per_bin: 5
evaluation:
  seed: 0
  first_robot: 0
  protocols: [with]
study_protocols: [with]
