# The thesis final test: the lidar slowed from 600 to 200 rpm to cut vibration and densify points.
lidar:
  rate_hz: 3.3333333333
controller:
  cruise_speed: 0.2
