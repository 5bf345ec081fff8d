"""Bilateral teleoperation: two targets' loops coupled over Zenoh (issue 17).

* :mod:`.slot`: the seqlock slots of float64 through which the loop and the daemon hand
  each other the two sides' states (shared memory, no lock);
* :mod:`.coupling`: the two coupling modes (position-position, position-force), each a
  :class:`~hapticbox.target.control.modes.Controller` registered like the built-in modes, with
  peer-loss ramping and the time-domain passivity controller (:mod:`.passivity`);
* :mod:`.message`: the ``hbox/<id>/teleop/state`` payload;
* :mod:`.delay`: the seeded delay line and loss model (a test facility);
* :mod:`.link`: the daemon's side: publishes this side's state, subscribes to the peer's,
  watches its liveliness, raises the events.
"""
