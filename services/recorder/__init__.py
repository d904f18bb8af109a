"""The recorder service: subscribes to the bus and writes everything to MCAP."""
