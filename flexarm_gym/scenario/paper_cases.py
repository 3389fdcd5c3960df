"""The events of the case studies of Gaz, Cristofaro and De Luca's paper."""

from __future__ import annotations

import numbers

import numpy as np

from flexarm_gym.scenario.actuator_faults import ActuatorFault
from flexarm_gym.scenario.contacts import Contact
from flexarm_gym.scenario.scenario import Scenario

__all__ = ["PAPER_CASES", "paper_case"]


def paper_case(number: int) -> Scenario:
    """Return the events of one of the paper's four case studies.

    1. motor 1 loses 90 % of its effectiveness at t = 5 s;
    2. motor 2 loses 90 % of its effectiveness at t = 5 s;
    3. motor 1 delivers 80 % from t = 5 s, motor 2 delivers 80 % from t = 10 s;
    4. F = (1, 1) N at o1 (end of link 1, s = l1 = 0.3 m) during [10, 12) s, and at o2e (tip of
       the forearm, s = l2 = 0.7 m) during [25, 27) s.

    Args:
        number: Case number, 1 to 4.

    Returns:
        The scenario, named ``"paper_case_<number>"``.

    Raises:
        ValueError: If ``number`` is not an int in 1..4.
    """
    if (
        isinstance(number, (bool, np.bool_))
        or not isinstance(number, numbers.Integral)
        or int(number) not in (1, 2, 3, 4)
    ):
        raise ValueError(f"paper_case number must be 1, 2, 3 or 4, got {number!r}")
    number = int(number)
    name = f"paper_case_{number}"
    if number == 1:
        return Scenario(faults=(ActuatorFault(joint=1, start=5.0, effectiveness=0.1),), name=name)
    if number == 2:
        return Scenario(faults=(ActuatorFault(joint=2, start=5.0, effectiveness=0.1),), name=name)
    if number == 3:
        return Scenario(
            faults=(
                ActuatorFault(joint=1, start=5.0, effectiveness=0.8),
                ActuatorFault(joint=2, start=10.0, effectiveness=0.8),
            ),
            name=name,
        )
    return Scenario(
        contacts=(
            Contact(link=1, position=0.3, start=10.0, end=12.0, force=(1.0, 1.0)),
            Contact(link=2, position=0.7, start=25.0, end=27.0, force=(1.0, 1.0)),
        ),
        name=name,
    )


PAPER_CASES: tuple[Scenario, ...] = tuple(paper_case(k) for k in (1, 2, 3, 4))
"""The paper's four case studies, ``PAPER_CASES[k - 1] == paper_case(k)``."""
