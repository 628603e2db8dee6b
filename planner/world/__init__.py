"""What the robot moves among: primitive obstacles, scenes and their YAML, point clouds, depth cameras."""
