"""The closed loop of the saucer: plant, sensors, flight computer and scenario events, single
and batched, with no MAVLink (offline flights, Monte Carlo campaigns, benchmarks)."""
