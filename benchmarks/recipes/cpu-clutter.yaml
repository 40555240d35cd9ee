# The cpu recipe with the evaluation's clutter in the collection bins: 15 objects per bin
# (the with-replacement bin's count) instead of 5. Table 1 on a design seed (0), robots held
# out of training (the evaluation's default), so that report seeds judge it afterwards.
#   handeye reproduce --preset cpu --config benchmarks/recipes/cpu-clutter.yaml --out DIR
# At a quarter of the size (cpu-quarter-15.yaml) the network learned nothing in such bins
# (BENCHMARKS.md, "Servo against the planner on held-out robots"); not yet run at full size.
loop:
  cell:
    objects:
      per_bin: 15
evaluation:
  seed: 0
