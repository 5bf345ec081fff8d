"""The hapticbox firmware sources (C11), shipped as package data.

``core/`` is the portable device side of docs/device-protocol.md, ``sil/`` its
software-in-the-loop HAL (built on demand by
:mod:`hapticbox.target.device.sil`), ``board/f411/`` the STM32F411 port and
``tests/`` the native unit tests. See ``README.md`` here.
"""
