"""The pose-graph solver (GTSAM) shared by the online loop closer and the offline back end."""
