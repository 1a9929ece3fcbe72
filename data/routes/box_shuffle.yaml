# A drive inside the thesis box (world frame, m / deg): forward, back, a quarter turn.
waypoints:
  - [0.24, 0.0]
  - [-0.24, 0.0]
  - [0.1, 0.0]
  - [0.0, 0.0, 90]
