"""Plant identification (``hbox identify``): excite the knob, fit the rigid-body model and the
first compliant mode, write a parameter-set fragment that makes the simulator its twin.

- :mod:`.signals`: the excitation, a pure function of time, and the runtime guard that keeps it
  within the torque and velocity limits;
- :mod:`.record`: "play this excitation on a device and give me the record" (the interface);
  :mod:`.driver` plays it on the simulator in-process, :mod:`.remote` on a running target over
  Zenoh (its excitation mode);
- :mod:`.fit`: least-squares estimates with standard errors from the residuals;
- :mod:`.twin`: the ``[sim.plant]`` fragment, the twin's replay and the report (markdown + PNG).
"""
