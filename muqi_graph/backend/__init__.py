"""The offline back end: a mission bag -> sweeps, KISS-ICP odometry, loops, the GTSAM pose graph."""
