"""`vital bench`: benchmarks that print figures; nothing here asserts on time. One module per
group: the lab (`lab`), training steps (`training`), policy inference (`policy`)."""
