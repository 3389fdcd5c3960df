"""What happens to the arm: actuator faults, sensor faults, contacts and the scenarios of them.

This package describes *what goes wrong* during an episode of the flexible arm, independently
of the dynamics: which motor stops delivering the torque it is commanded (and how), and where,
when and how hard the environment pushes on a link. It implements the events of the case studies
of Gaz, Cristofaro, De Luca, "Detection and isolation of actuator faults and collisions for a
flexible robot arm" (:func:`paper_case`), and a seeded generator of random ones for training and
evaluation (:class:`ScenarioDistribution`).

Conventions (those of the paper): joints and links are numbered 1 and 2; times are in s,
torques in N m, forces in N, expressed in the world frame and exerted by the environment *on*
the robot; a contact position is the arc length in m along its link, measured from the link's
joint. Every time window is half-open, ``[start, end)``.

Design:

* :class:`ActuatorFault`, :class:`Contact` and :class:`Scenario` are frozen, validated value
  objects: invalid parameters raise :class:`ValueError` naming the field and the bad value at
  construction, so a scenario that exists is a scenario that makes sense. They round-trip
  exactly through plain dicts and JSON (``from_dict(to_dict(x)) == x``), which lets scenarios
  be logged next to results and replayed.
* A stuck (lock-in-place) fault with no explicit value holds the torque delivered at its onset,
  which is state. That state lives in :class:`FaultRuntime`, not in the scenario, so one
  scenario can drive many environments and be reset without copying.

Modules, one concept each (this package re-exports their public names):

* :mod:`~flexarm_gym.scenario.actuator_faults`: :class:`ActuatorFault` and its kinds;
* :mod:`~flexarm_gym.scenario.sensor_faults`: :class:`SensorFault`, the sensors and kinds;
* :mod:`~flexarm_gym.scenario.contacts`: :class:`Contact` and its force profiles;
* :mod:`~flexarm_gym.scenario.scenario`: :class:`Scenario` (a timeline of them) and
  :class:`FaultRuntime`;
* :mod:`~flexarm_gym.scenario.distribution`: :class:`ScenarioDistribution` (random scenarios);
* :mod:`~flexarm_gym.scenario.paper_cases`: the paper's four cases.

It describes events only; the engine applies them. It may import :mod:`flexarm_gym.validation`
and :mod:`flexarm_gym.dynamics`.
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
