"""What happens to the arm: actuator faults, sensor faults, contacts and the scenarios of them.

:mod:`~flexarm_gym.scenario.scenarios` defines :class:`ActuatorFault`, :class:`SensorFault`,
:class:`Contact`, :class:`Scenario` (a timeline of them), :class:`ScenarioDistribution`
(random scenarios) and the paper's four cases. It describes events only; the engine applies
them. It may import :mod:`flexarm_gym.validation` and :mod:`flexarm_gym.dynamics`.
"""
