# Table 1's evaluation in the cell without the arm's unsensed kinematic error (the
# default cell's arm reads its pose 2 cm off, smoothly per robot, and cannot sense it):
#   handeye evaluate --checkpoint models/handeye-cpu.pt --protocol with --workers 2 \
#       --seed 1000 --objects novel --config benchmarks/recipes/eval-no-arm-error.yaml --out DIR
cell:
  variation:
    kinematic_error_xy: 0.0
