"""The one table of isolation labels of the fault-detection benchmark.

Every detector's isolation output, every ground-truth label of the labelled data and every
row of the confusion matrices use these integer codes, in this order:

====  ======================  ==================================================
code  label                   what happened
====  ======================  ==================================================
0     ``none``                nothing (fault-free), or a detector that names nothing
1     ``actuator_1``          a fault of motor 1 (:class:`flexarm_gym.ActuatorFault`)
2     ``actuator_2``          a fault of motor 2
3-7   ``sensor_<name>``       a fault of one sensor, in :data:`flexarm_gym.scenario.SENSORS`
                              order (theta_1, theta_2, theta_1_rate, theta_2_rate, y_tip)
8     ``contact_link_1``      a contact on link 1 (:class:`flexarm_gym.Contact`)
9     ``contact_link_2``      a contact on link 2, the forearm
====  ======================  ==================================================

The per-class scores group the codes into the classes ``actuator``, ``sensor`` and
``contact`` (:data:`LABEL_CLASSES`).
"""

from __future__ import annotations

import numpy as np

from flexarm_gym.scenario import SENSORS

__all__ = [
    "ACTUATOR_1",
    "ACTUATOR_2",
    "CLASS_NAMES",
    "CONTACT_LINK_1",
    "CONTACT_LINK_2",
    "LABELS",
    "LABEL_CLASSES",
    "NONE",
    "SENSOR_CODES",
    "SHARED_LABELS",
    "active_labels",
    "label_class",
    "label_code",
]

#: The labels, indexed by their code.
LABELS: tuple[str, ...] = (
    "none",
    "actuator_1",
    "actuator_2",
    *(f"sensor_{name}" for name in SENSORS),
    "contact_link_1",
    "contact_link_2",
)

NONE = 0
ACTUATOR_1 = 1
ACTUATOR_2 = 2
#: The sensor labels' codes, in :data:`flexarm_gym.scenario.SENSORS` order.
SENSOR_CODES: tuple[int, ...] = tuple(range(3, 3 + len(SENSORS)))
CONTACT_LINK_1 = 3 + len(SENSORS)
CONTACT_LINK_2 = CONTACT_LINK_1 + 1

#: The classes of the per-class scores, after ``none`` (class 0).
CLASS_NAMES: tuple[str, ...] = ("none", "actuator", "sensor", "contact")

#: Each label's class index in :data:`CLASS_NAMES`, indexed by label code.
LABEL_CLASSES: np.ndarray = np.array([0, 1, 1, *([2] * len(SENSORS)), 3, 3], dtype=np.int64)
LABEL_CLASSES.setflags(write=False)


#: Labels no detector of the residual can tell apart, as (event label, the label it may
#: share): a link-1 contact's generalized force J^T F is (tau, 0, ..., 0) (link 1 is rigid),
#: the direction e1 in which motor 1's torque enters, so the residual of a link-1 contact is
#: a motor-1 fault's (``tests/test_fdi.py::test_a_link_1_contact_and_a_motor_1_fault_push_
#: the_residual_the_same_way``). The protocol's class F1 counts ``actuator_1`` for a link-1
#: contact as a right isolation; its label confusion matrix and ``f1_strict`` do not.
SHARED_LABELS: tuple[tuple[int, int], ...] = ((CONTACT_LINK_1, ACTUATOR_1),)


def label_code(label: str) -> int:
    """The code of ``label`` (one of :data:`LABELS`).

    Raises:
        ValueError: If ``label`` is not one of :data:`LABELS`.
    """
    try:
        return LABELS.index(label)
    except ValueError:
        raise ValueError(f"unknown isolation label {label!r}; known: {LABELS}") from None


def label_class(codes: np.ndarray | int) -> np.ndarray:
    """The class index (:data:`CLASS_NAMES`) of each label code.

    Raises:
        ValueError: If a code is not one of the table's.
    """
    codes = np.asarray(codes)
    if codes.size and (codes.min() < 0 or codes.max() >= len(LABELS)):
        raise ValueError(f"label codes must be in 0..{len(LABELS) - 1}, got {codes!r}")
    return LABEL_CLASSES[codes]


def active_labels(
    fault_active: np.ndarray, contact_active: np.ndarray, sensor_fault_active: np.ndarray
) -> np.ndarray:
    """Which labels hold, as a (..., len(LABELS)) bool array, from the env's ground truth.

    Args:
        fault_active: (..., 2) the env's ``info["fault_active"]`` (per joint).
        contact_active: (..., 2) ``info["contact_active"]`` (per link).
        sensor_fault_active: (..., 5) ``info["sensor_fault_active"]`` (SENSORS order).

    Returns:
        Column 0 (``none``) where nothing acts; the others as the infos say.
    """
    fault_active = np.asarray(fault_active, dtype=bool)
    contact_active = np.asarray(contact_active, dtype=bool)
    sensor_fault_active = np.asarray(sensor_fault_active, dtype=bool)
    events = np.concatenate([fault_active, sensor_fault_active, contact_active], axis=-1)
    return np.concatenate([~events.any(axis=-1, keepdims=True), events], axis=-1)
