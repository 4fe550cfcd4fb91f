"""Hardware: a real VNA over SCPI, a screw robot over G-code, the bench that joins them, and a
loopback bench (simulated instruments on 127.0.0.1) that tests the whole path.

Registered components (``[hardware]`` tables; ``tunekit list hardware``):

- ``bench``: a VNA + a robot behind soft limits, a maximum move per step and a journal; as a
  ``FilterModel`` it has one unit (``Bench.filter_model()``);
- ``scpi-vna``: a network analyzer over SCPI (PyVISA; R&S ZNB/ZND, Keysight ENA and PNA);
- ``serial-robot``: a GRBL-style G-code screw robot over pyserial (``socket://`` URLs too);
- ``robots``: several robot controllers as one robot (a filter with more screws than one has axes);
- ``gantry-robot``: one GRBL gantry carrying one screwdriver from screw to screw (dead-reckoned).

Commands: ``tunekit bench serve`` (the loopback bench for a person to try), ``tunekit bench
journal-to-dataset``, ``tunekit apply`` (tune one unit with a trained policy).
"""

from tunekit.hookspecs import hookimpl


@hookimpl
def register_hardware_backends(register):
    from tunekit.hardware.bench import Bench
    from tunekit.hardware.gantry_robot import GantryRobot
    from tunekit.hardware.multi_robot import MultiRobot
    from tunekit.hardware.scpi_vna import ScpiVna
    from tunekit.hardware.serial_robot import SerialRobot

    register(Bench, "bench")
    register(ScpiVna, "scpi-vna")
    register(SerialRobot, "serial-robot")
    register(MultiRobot, "robots")
    register(GantryRobot, "gantry-robot")
