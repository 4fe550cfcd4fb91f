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

The components are registered by ``"module:Class"`` path with their parameter models
(``tunekit.hardware.params``, no torch): importing the package (the plugin manager does) and
reading the registry import neither torch nor the instrument code.
"""

from tunekit.hookspecs import hookimpl


@hookimpl
def register_hardware_backends(register):
    register("tunekit.hardware.bench:Bench", "bench", params="tunekit.hardware.params:BenchParams")
    register("tunekit.hardware.scpi_vna:ScpiVna", "scpi-vna", params="tunekit.hardware.params:ScpiVnaParams")
    register("tunekit.hardware.serial_robot:SerialRobot", "serial-robot", params="tunekit.hardware.params:SerialRobotParams")
    register("tunekit.hardware.multi_robot:MultiRobot", "robots", params="tunekit.hardware.params:MultiRobotParams")
    register("tunekit.hardware.gantry_robot:GantryRobot", "gantry-robot", params="tunekit.hardware.params:GantryRobotParams")
