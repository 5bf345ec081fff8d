"""The Haptic Box's figures, in one place.

Every figure carries its source, as in ``shared/haptic-box.md``:

* ``[seed]``: taken from the thesis (chapter or appendix given);
* ``[derived]``: computed from seed figures;
* ``[assumed]``: our own engineering assumption. Every assumed figure is only
  the *default* of a parameter in :mod:`hapticbox.common.params`; change it there.

Units are SI throughout: rad, rad/s, N·m, kg·m², A, V, s. Angles and torques
are *at the knob* unless a name says ``motor``.
"""

from __future__ import annotations

import math
from typing import Final

# --- transmission -----------------------------------------------------------
PINION_TEETH: Final = 18  # [seed] ch. 3
SPROCKET_TEETH: Final = 128  # [seed] ch. 3
GEAR_RATIO: Final = SPROCKET_TEETH / PINION_TEETH  # knob : motor = 7.111 [seed] ch. 3

# --- motor: Maxon RE40 150 W, 48 V ------------------------------------------
MOTOR_TORQUE_CONSTANT: Final = 60.3e-3  # K_a, N·m/A [seed] B.1
ROTOR_INERTIA_MOTOR: Final = 134e-7  # kg·m² (134 g·cm²) [seed] B.1
ROTOR_INERTIA_KNOB: Final = ROTOR_INERTIA_MOTOR * GEAR_RATIO**2  # 6.78e-4 kg·m² [derived]
MOTOR_RESISTANCE: Final = 1.16  # Ω [seed] B.1
MOTOR_INDUCTANCE: Final = 0.33e-3  # H [seed] B.1
MOTOR_NO_LOAD_CURRENT: Final = 69e-3  # A [seed] B.1
MOTOR_FRICTION_MOTOR: Final = MOTOR_TORQUE_CONSTANT * MOTOR_NO_LOAD_CURRENT  # 4.2 mN·m [derived]
MOTOR_FRICTION_KNOB: Final = MOTOR_FRICTION_MOTOR * GEAR_RATIO  # ≈ 30 mN·m [derived]
MOTOR_MAX_CONTINUOUS_CURRENT: Final = 3.33  # A [seed] B.1
MOTOR_MAX_SPEED_RPM: Final = 8200.0  # motor rpm [seed] B.1
MOTOR_MAX_SPEED_KNOB: Final = MOTOR_MAX_SPEED_RPM * 2 * math.pi / 60 / GEAR_RATIO  # rad/s [derived]
SUPPLY_VOLTAGE: Final = 48.0  # V, amplifier bus = motor nominal voltage [assumed]

# --- mechanics at the knob --------------------------------------------------
KNOB_SIDE_INERTIA: Final = 1.5e-4  # knob + sprocket + shaft, kg·m² [assumed]
KNOB_FRONT_FRACTION: Final = 1.0 / 3.0  # share of it in front of the transducer [assumed]
CHAIN_COULOMB_FRICTION: Final = 10e-3  # N·m, chain and bearings [assumed]
CHAIN_VISCOUS_FRICTION: Final = 1e-3  # N·m·s/rad [assumed]
CHAIN_STIFFNESS: Final = 500.0  # N·m/rad at the knob, when compliance is on [assumed]
CHAIN_DAMPING: Final = 0.02  # N·m·s/rad across the chain, when compliance is on [assumed]

# --- amplifier: Copley 413CE in current mode --------------------------------
AMP_GAIN: Final = -0.6385  # K_av, A/V (note the sign) [seed] 6.3
AMP_REFERENCE_LIMIT: Final = 10.0  # ±V differential reference [seed] 3.1.1
AMP_PEAK_CURRENT: Final = 16.0  # A [seed] C.3
AMP_CONTINUOUS_CURRENT: Final = 12.0  # A [seed] C.3
AMP_PEAK_TIME: Final = 1.0  # s at peak current before I²t fold-back [assumed]
AMP_CURRENT_LAG: Final = 0.3e-3  # s, first-order current-loop lag [assumed]
KNOB_TORQUE_PER_VOLT: Final = MOTOR_TORQUE_CONSTANT * GEAR_RATIO * AMP_GAIN  # -0.274 N·m/V [derived]
KNOB_TORQUE_LIMIT: Final = abs(KNOB_TORQUE_PER_VOLT) * AMP_REFERENCE_LIMIT  # 2.74 N·m [derived]

# --- DAQ: NI PCI-6052E (analog), NI PCI-6602 (counters) ---------------------
DAC_BITS: Final = 16  # [seed] B.5
ADC_BITS: Final = 16  # [seed] B.5
ADC_RANGE: Final = 10.0  # ±V [seed] B.5
COUNTER_TIMEBASE_HZ: Final = 80e6  # edge time stamps [seed] B.6

# --- encoders ---------------------------------------------------------------
ENCODER_LINES: Final = 500  # HEDS-5540A [seed] 6.1
ENCODER_COUNTS_PER_MOTOR_REV: Final = 4 * ENCODER_LINES  # 4X decoding [seed] 6.1
ENCODER_COUNTS_PER_REV: Final = ENCODER_COUNTS_PER_MOTOR_REV * GEAR_RATIO  # 14 222.2 [derived]
ENCODER_STEP: Final = 2 * math.pi / ENCODER_COUNTS_PER_REV  # Δ = 4.42e-4 rad [derived]
MONITOR_LINES: Final = 5000  # Scancon, validation only [seed] 6.1
MONITOR_COUNTS_PER_MOTOR_REV: Final = 4 * MONITOR_LINES  # [seed] 6.1
MONITOR_COUNTS_PER_REV: Final = MONITOR_COUNTS_PER_MOTOR_REV * GEAR_RATIO  # 142 222 [derived]
MONITOR_STEP: Final = 2 * math.pi / MONITOR_COUNTS_PER_REV  # 4.42e-5 rad [derived]
ENCODER_PHASE: Final = 0.5  # fraction of a count the knob sits from an edge at power-up [assumed]

# --- torque transducer ------------------------------------------------------
TRANSDUCER_CAPACITY: Final = 10.0  # N·m [seed] 6.3
TRANSDUCER_GAIN: Final = 1.0  # K_t, N·m/V (calibrated 1.027, corrected to 1.0) [seed] 6.3
TRANSDUCER_NOISE: Final = 0.02  # V rms, white [assumed]
TRANSDUCER_STIFFNESS: Final = 2000.0  # N·m/rad, when its compliance is on [assumed]
TRANSDUCER_DAMPING: Final = 0.01  # N·m·s/rad, when its compliance is on [assumed]
TRANSDUCER_KF_Q: Final = 0.0005  # scalar Kalman process noise [seed] 6.3
TRANSDUCER_KF_R: Final = 0.1  # scalar Kalman measurement noise [seed] 6.3

# --- operator's hand (simulation only) --------------------------------------
HAND_INERTIA: Final = 2e-4  # kg·m² at the knob [assumed]
GRASP_DAMPING: Final = 0.02  # N·m·s/rad [assumed]
GRASP_STIFFNESS: Final = 1.5  # N·m/rad [assumed]

# --- timing -----------------------------------------------------------------
SAMPLE_PERIOD: Final = 1e-3  # T, s: force loop at 1 kHz [seed] 6.1
VISUAL_RATE_MIN: Final = 30.0  # Hz [seed] 6.1
SIM_SUBSTEPS: Final = 10  # integration sub-steps per tick: 10 kHz at T = 1 ms [assumed]
