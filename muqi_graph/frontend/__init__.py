"""The online side: PF SLAM, exploration and route following, the safety monitor, the recorder."""
