"""``hbox trace``: placeholder replaced below."""
