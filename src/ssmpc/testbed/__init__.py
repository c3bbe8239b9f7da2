"""The simulated testbed: designs, MuJoCo plant, actuation, tracker, data protocols, references."""

from ssmpc.testbed.design import Design, DesignError, list_designs, load_design, resolve_design
from ssmpc.testbed.plant import INPUT_NAMES, MEASUREMENT_NAMES, SimulationUnstableError, TestbedPlant
from ssmpc.testbed.references import REFERENCE_NAMES, generate_reference, load_reference

__all__ = [
    "Design",
    "DesignError",
    "INPUT_NAMES",
    "MEASUREMENT_NAMES",
    "REFERENCE_NAMES",
    "SimulationUnstableError",
    "TestbedPlant",
    "generate_reference",
    "list_designs",
    "load_design",
    "load_reference",
    "resolve_design",
]
