"""vital_nodes: rclpy nodes, thin adapters over sim_bridge and vital. The only package that imports rclpy."""
