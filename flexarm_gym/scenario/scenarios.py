"""The scenario package's public names under the path of the module they were first written in.

Kept so that ``from flexarm_gym.scenario.scenarios import Scenario`` (in saved notebooks and
scripts) keeps working; the code lives in the modules of :mod:`flexarm_gym.scenario`, one
concept each, and new code imports from the package.
"""

from flexarm_gym.scenario.actuator_faults import FAULT_KINDS, ActuatorFault
from flexarm_gym.scenario.contacts import CONTACT_PROFILES, Contact
from flexarm_gym.scenario.distribution import ScenarioDistribution
from flexarm_gym.scenario.paper_cases import PAPER_CASES, paper_case
from flexarm_gym.scenario.scenario import FaultRuntime, Scenario
from flexarm_gym.scenario.sensor_faults import SENSOR_FAULT_KINDS, SENSORS, SensorFault

__all__ = [
    "CONTACT_PROFILES",
    "FAULT_KINDS",
    "PAPER_CASES",
    "SENSORS",
    "SENSOR_FAULT_KINDS",
    "ActuatorFault",
    "Contact",
    "FaultRuntime",
    "Scenario",
    "ScenarioDistribution",
    "SensorFault",
    "paper_case",
]
