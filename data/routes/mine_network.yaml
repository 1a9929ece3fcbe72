# The whole built-in mine network (muqi simulate --world mine --route data/routes/mine_network.yaml
# --duration 3600): every drift once or more, each cross-cut to 0.5 m from the end of its centreline
# (2.5 m from the face: a face must be surveyed to measure its advance), the access drift's last,
# after the return to the start (the robot starts 6 m from that face, as far as the A2 reaches);
# world frame, m.
waypoints:
  - [-3.0, 13.0]
  - [0.0, 0.0]
  - [19.0, -2.0]
  - [20.938, -17.504]
  - [19.0, -2.0]
  - [38.0, -4.0]
  - [50.0, 8.0]
  - [63.505, 9.929]
  - [50.0, 8.0]
  - [44.0, 26.0]
  - [27.0, 26.5]
  - [25.073, 39.505]
  - [27.0, 26.5]
  - [19.0, -2.0]
  - [27.0, 26.5]
  - [10.0, 27.0]
  - [-3.0, 13.0]
  - [-16.027, 14.533]
  - [-19.503, 14.942]
