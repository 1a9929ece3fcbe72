# A 237 m loop of SubT cave with a dead-end spur, composed of the DARPA SubT cave tiles
# (../shared/data/worlds/subt/, see its README: osrf/subt, Apache-2.0; not in this repository).
# Tiles join at their openings: circular ends of radius 2.13 m centred 2.0 m above the tile's
# z = 0, on the tile's bounding faces (straight: y = -40.13 and 39.87; L and 3-way: x = 10,
# y = 10, and the 3-way's x = -10). Placed on a 20 m grid:
#   two straights along y (x = 0 and x = -20, y -40..40), an L tile at each corner but the
#   north-east one, where a 3-way leaves a 10 m spur to the east, open at its end (capped). The
#   3-way's junction is at (0, 2.5) in its own frame: (0, 47.5) here.
# Centre line: 2 x 80 m + 3 quarter circles of radius 10 m (15.7 m each) + 3-way 20 m along the
# loop + 10 m spur = 237 m.
description: >-
  A 237 m loop of SubT cave (two 80 m straights, three L tiles, a 3-way with a 10 m spur open
  at its end) composed of the DARPA SubT cave tiles on a 20 m grid; uneven floors.
tiles:
  - mesh: ../../../shared/data/worlds/subt/cave_straight_80m.dae   # east straight, x = 0
    pose: [0.0, 0.13, 0.0, 0.0]
  - mesh: ../../../shared/data/worlds/subt/cave_3way_20m.dae       # north-east: loop + spur
    pose: [0.0, 50.0, 0.0, 180.0]
  - mesh: ../../../shared/data/worlds/subt/cave_L_20m.dae          # north-west corner
    pose: [-20.0, 50.0, 0.0, -90.0]
  - mesh: ../../../shared/data/worlds/subt/cave_straight_80m.dae   # west straight, x = -20
    pose: [-20.0, 0.13, 0.0, 0.0]
  - mesh: ../../../shared/data/worlds/subt/cave_L_20m.dae          # south-west corner
    pose: [-20.0, -50.0, 0.0, 0.0]
  - mesh: ../../../shared/data/worlds/subt/cave_L_20m.dae          # south-east corner
    pose: [0.0, -50.0, 0.0, 90.0]
start: [0.0, 0.0, 90.0]
# once round the loop, anticlockwise, through the 3-way's junction (not into the spur)
route:
  - [0.0, 0.25]
  - [0.0, 38.0]
  - [0.0, 46.5]
  - [-5.0, 48.5]
  - [-10.0, 50.0]
  - [-17.07, 47.07]
  - [-20.0, 40.0]
  - [-20.0, -40.0]
  - [-17.07, -47.07]
  - [-10.0, -50.0]
  - [-2.93, -47.07]
  - [0.0, -40.0]
  - [0.0, 0.0]
cap_ends: true  # the spur's open end (seen as open from the spur, not from the start)
