"""Hardware side of the rig interface: the serial protocol, the serial driver, the device emulator.

- :mod:`.protocol` -- the binary serial protocol (pure functions, no I/O)
- :mod:`.serial_rig` -- :class:`SerialRig`, a :class:`cartpole_ros.core.rig_interface.Rig` over pyserial
- :mod:`.emulator` -- ``cartpole device-emulator``: the firmware on a pseudo-terminal, simulator inside
- :mod:`.example_backend` -- the tutorial's small example driver (docs/hardware.md)
"""
