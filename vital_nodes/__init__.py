"""vital_nodes: rclpy nodes, thin adapters over sim_bridge and vital. The only package that imports rclpy."""

import vital  # noqa: F401  (sets torch's thread wait policy before a node imports torch)
