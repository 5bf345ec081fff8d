"""The host: the ``hbox`` CLI, telemetry, plots and the meshcat scene."""
