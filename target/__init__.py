"""The target: device I/O, estimation, control and safety, owned by one real-time loop."""
