"""``hbox check``: a guided self-test of a connected device before anything is rendered on it.

Small, bounded excitation (≤ 10 % of the torque limit, ≤ 0.5 s per pulse, the safety layer
active throughout) played by the target's excitation mode, telemetry recorded over Zenoh,
and a table: encoder direction against the commanded torque's sign (naming the setting to
flip), counts per revolution, the transducer's offset, sign and gain, the e-stop and
amplifier-fault lines (interactive), the device watchdog, the loop's timing.

* :mod:`~hapticbox.host.check.plan`: the excitation tables and the sets that carry them;
* :mod:`~hapticbox.host.check.analysis`: what the recordings say, row by row;
* :mod:`~hapticbox.host.check.session`: the run against a target (deploy, start, record,
  stop, the previous set back);
* :mod:`~hapticbox.host.check.report`: the table and the JSON.
"""
