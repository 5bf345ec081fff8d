"""The ``hbox`` command line: one module per command, registered in :mod:`.main`."""
