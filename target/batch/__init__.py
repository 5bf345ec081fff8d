"""The real-time loop vectorised over a grid: G copies of the simulated Haptic Box at once.

:class:`~hapticbox.target.batch.loop.BatchLoop` runs the same tick as
:class:`~hapticbox.target.loop.loop.Loop` on :class:`~hapticbox.target.device.sim.SimDevice`
(read → estimate → control → passivity → safety → write) for G grid points in
numpy arrays of shape ``(G,)``; the parameters that vary per point (the
environment's k, b, I and the operator's hand) are arrays. It exists for
Z-width sweeps (``hbox zwidth``), where thousands of 2 s runs must take
seconds. See each module for what is exactly the sequential arithmetic and
what is a documented equivalent.
"""
