"""Files in and out: rosbag2 bags, CDR messages, g2o graphs, CARMEN logs, routes, trajectories,
YAML."""
