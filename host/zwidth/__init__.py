"""Z-width sweeps of the simulated Haptic Box: which (k, b, I) render stably, per mode and estimator.

* :mod:`~hapticbox.host.zwidth.cases`: the operator cases (firm grasp, light grasp, released knob);
* :mod:`~hapticbox.host.zwidth.criterion`: the instability criterion;
* :mod:`~hapticbox.host.zwidth.grid`: the ``--grid`` spec;
* :mod:`~hapticbox.host.zwidth.sweep`: sweeps on the batch loop, and the sequential reference;
* :mod:`~hapticbox.host.zwidth.plot`: the stable/unstable map;
* :mod:`~hapticbox.host.zwidth.table`: the thesis' stability table beside the simulator's limits.
"""
