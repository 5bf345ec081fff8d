"""Control: virtual environments and the modes that render them (thesis ch. 4 and 6.4).

Sign convention, used everywhere in this package:

* ``τ_ref`` is the torque the operator should have to apply to the knob to
  move the virtual environment (eq. 6.11: τ_ref = I·θ̈ + b·θ̇ + k·θ), and so
  what the transducer would read if the rendering were perfect;
* ``τ_meas`` is the transducer's reading, K_t·V: the torque the operator puts
  into the shaft, positive towards +θ;
* a controller's output is the **knob torque the motor should apply**,
  N·m, positive towards +θ. Open-loop impedance gives −τ_ref: the device
  pushes back.
"""
