"""The harness's `hexa` commands (entry points of the ``hexa.commands``
group, see ``offboard/commands.py``).  Imported by ``hexa --help``: it
imports nothing heavy."""
from __future__ import annotations

from offboard.commands import Command

SIM = Command("fly a scenario against the built-in plant (the main job)",
              "sitl.run:add_sim_arguments", "sitl.run:sim_main", 10)
PLANT = Command("the simulated vehicle alone, as a PX4 SITL (MAVSDK udpin://127.0.0.1:14540, QGC on 14550)",
                "sitl.runner:add_arguments", "sitl.runner:plant_main", 15)
SWEEP = Command("fly a scenario over many passive environments and judge each run",
                "sitl.sweep.cli:add_arguments", "sitl.sweep.cli:sweep_main", 70)
BENCH = Command("measure the speed targets (medians)", "sitl.bench.main:add_arguments", "sitl.bench.main:bench_main", 80)
