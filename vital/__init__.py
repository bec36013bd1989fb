"""vital: data, learning and evaluation for VITaL Lab. No ROS imports here."""
