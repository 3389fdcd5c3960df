"""Tests of flexarm_gym.scenario: faults, contacts, scenarios, runtime and random generation."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from roundoff import ELEMENTARY, gamma

from flexarm_gym.scenario import (
    CONTACT_PROFILES,
    FAULT_KINDS,
    PAPER_CASES,
    ActuatorFault,
    Contact,
    FaultRuntime,
    Scenario,
    ScenarioDistribution,
    paper_case,
)

U = np.array([2.0, -3.0])


def delivered(faults, t, u=U, runtime=None):
    rt = runtime if runtime is not None else FaultRuntime(Scenario(faults=list(faults)))
    return rt.delivered_torque(t, u)


# One valid fault of every kind, with a window, used by several tests.
ONE_OF_EACH = [
    ActuatorFault(joint=1, start=1.0, end=4.0, effectiveness=0.25),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="bias", bias=0.5),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="stuck"),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="stuck", value=-0.7),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="total_loss"),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="drift", rate=0.2),
    ActuatorFault(joint=1, start=1.0, end=4.0, kind="drift", rate=-0.2, bias=0.3),
    ActuatorFault(
        joint=1, start=1.0, end=4.0, kind="intermittent", effectiveness=0.0, period=1.0, duty=0.5
    ),
]


# ------------------------------------------------------------------ delivered torque per kind


def test_paper_case_1_effectiveness():
    rt = FaultRuntime(paper_case(1))
    np.testing.assert_array_equal(rt.delivered_torque(0.0, U), U)
    np.testing.assert_array_equal(rt.delivered_torque(4.999, U), U)
    np.testing.assert_allclose(rt.delivered_torque(5.0, U), [0.2, -3.0])
    np.testing.assert_allclose(rt.delivered_torque(29.0, U), [0.2, -3.0])


def test_paper_case_2_and_3():
    rt = FaultRuntime(paper_case(2))
    np.testing.assert_allclose(rt.delivered_torque(6.0, U), [2.0, -0.3])
    rt = FaultRuntime(paper_case(3))
    np.testing.assert_allclose(rt.delivered_torque(4.0, U), U)
    np.testing.assert_allclose(rt.delivered_torque(7.0, U), [1.6, -3.0])
    np.testing.assert_allclose(rt.delivered_torque(10.0, U), [1.6, -2.4])


@pytest.mark.parametrize(
    ("fault", "inside"),
    [
        (ActuatorFault(joint=1, start=1.0, end=4.0, effectiveness=0.25), 0.5),
        (ActuatorFault(joint=1, start=1.0, end=4.0, kind="bias", bias=0.5), 2.5),
        (ActuatorFault(joint=1, start=1.0, end=4.0, kind="stuck", value=-0.7), -0.7),
        (ActuatorFault(joint=1, start=1.0, end=4.0, kind="total_loss"), 0.0),
        (ActuatorFault(joint=1, start=1.0, end=4.0, kind="drift", rate=0.2), 2.0 + 0.2 * 1.5),
    ],
)
def test_kind_before_inside_after(fault, inside):
    rt = FaultRuntime(Scenario(faults=[fault]))
    np.testing.assert_array_equal(rt.delivered_torque(0.5, U), U)
    out = rt.delivered_torque(2.5, U)
    assert out[0] == pytest.approx(inside)
    assert out[1] == U[1]
    np.testing.assert_array_equal(rt.delivered_torque(4.0, U), U)  # end is exclusive
    np.testing.assert_array_equal(rt.delivered_torque(10.0, U), U)


def test_fault_on_joint_2_leaves_joint_1():
    f = ActuatorFault(joint=2, start=0.0, kind="total_loss")
    np.testing.assert_array_equal(delivered([f], 1.0), [2.0, 0.0])


def test_start_is_inclusive():
    f = ActuatorFault(joint=1, start=1.0, kind="total_loss")
    assert delivered([f], 1.0)[0] == 0.0
    assert delivered([f], np.nextafter(1.0, 0.0))[0] == 2.0


def test_stuck_latches_delivered_torque_at_onset():
    f = ActuatorFault(joint=1, start=1.0, end=3.0, kind="stuck")
    rt = FaultRuntime(Scenario(faults=[f]))
    assert rt.delivered_torque(0.9, [5.0, 0.0])[0] == 5.0
    assert rt.delivered_torque(1.0, [1.5, 0.0])[0] == 1.5  # latched here
    assert rt.delivered_torque(2.0, [-4.0, 0.0])[0] == 1.5
    assert rt.delivered_torque(2.999, [9.0, 0.0])[0] == 1.5
    assert rt.delivered_torque(3.0, [9.0, 0.0])[0] == 9.0  # released


def test_stuck_latches_first_call_after_start():
    f = ActuatorFault(joint=2, start=1.0, kind="stuck")
    rt = FaultRuntime(Scenario(faults=[f]))
    rt.delivered_torque(0.5, [0.0, 7.0])
    assert rt.delivered_torque(1.25, [0.0, -2.0])[1] == -2.0
    assert rt.delivered_torque(5.0, [0.0, 3.0])[1] == -2.0


def test_reset_clears_latch():
    f = ActuatorFault(joint=1, start=1.0, kind="stuck")
    rt = FaultRuntime(Scenario(faults=[f]))
    assert rt.delivered_torque(1.0, [1.5, 0.0])[0] == 1.5
    assert rt.delivered_torque(2.0, [3.0, 0.0])[0] == 1.5
    rt.reset()
    assert rt.delivered_torque(0.0, [3.0, 0.0])[0] == 3.0
    assert rt.delivered_torque(1.0, [-0.5, 0.0])[0] == -0.5
    assert rt.delivered_torque(2.0, [3.0, 0.0])[0] == -0.5


def test_runtime_rejects_time_going_back():
    rt = FaultRuntime(paper_case(1))
    rt.delivered_torque(2.0, U)
    rt.delivered_torque(2.0, U)  # equal times are fine (nondecreasing)
    with pytest.raises(ValueError, match="reset"):
        rt.delivered_torque(1.0, U)
    rt.reset()
    rt.delivered_torque(1.0, U)


def test_intermittent_on_off_pattern():
    f = ActuatorFault(
        joint=1, start=2.0, end=6.0, kind="intermittent", effectiveness=0.1, period=1.0, duty=0.3
    )
    times = [1.9, 2.0, 2.1, 2.29, 2.3, 2.5, 2.99, 3.0, 3.2, 3.4, 5.1, 5.5, 6.0, 6.1]
    on = [0, 1, 1, 1, 0, 0, 0, 1, 1, 0, 1, 0, 0, 0]
    rt = FaultRuntime(Scenario(faults=[f]))
    sc = Scenario(faults=[f])
    for t, expect in zip(times, map(bool, on), strict=True):
        out = rt.delivered_torque(t, U)
        assert out[0] == pytest.approx(0.2 if expect else 2.0), t
        assert f.is_active(t) is expect, t
        assert bool(sc.fault_active(t)[0]) is expect, t


def test_intermittent_period_boundaries_with_accumulated_time():
    # t accumulated from 1 ms substeps lands a few ulps off exact period boundaries
    f = ActuatorFault(
        joint=1, start=1.0, kind="intermittent", effectiveness=0.0, period=0.1, duty=0.5
    )
    rt = FaultRuntime(Scenario(faults=[f]))
    t, pattern = 0.0, []
    for _ in range(1400):
        pattern.append(rt.delivered_torque(t, [1.0, 0.0])[0] == 0.0)
        t += 0.001
    pattern = np.array(pattern)
    assert not pattern[:1000].any()
    # from 1 s: 50 substeps on, 50 off, repeatedly
    expected = np.tile(np.r_[np.ones(50, bool), np.zeros(50, bool)], 4)
    np.testing.assert_array_equal(pattern[1000:], expected)


def test_intermittent_duty_one_is_always_on():
    f = ActuatorFault(joint=1, start=0.0, kind="intermittent", effectiveness=0.5, duty=1.0)
    for t in np.linspace(0.0, 5.0, 101):
        assert f.is_active(t)


def test_drift_grows_and_clips():
    f = ActuatorFault(joint=2, start=1.0, kind="drift", rate=-0.5, bias=0.3)
    rt = FaultRuntime(Scenario(faults=[f]))
    assert rt.delivered_torque(1.0, [0.0, 1.0])[1] == pytest.approx(1.0)
    assert rt.delivered_torque(1.2, [0.0, 1.0])[1] == pytest.approx(0.9)
    assert rt.delivered_torque(1.6, [0.0, 1.0])[1] == pytest.approx(0.7)  # clipped at -0.3
    assert rt.delivered_torque(100.0, [0.0, 1.0])[1] == pytest.approx(0.7)
    # negative cap means the same as its magnitude
    g = dataclasses.replace(f, bias=-0.3, rate=0.5)
    assert delivered([g], 50.0, [0.0, 1.0])[1] == pytest.approx(1.3)


def test_drift_uncapped():
    f = ActuatorFault(joint=1, start=0.0, kind="drift", rate=0.1)
    assert delivered([f], 100.0, [0.0, 0.0])[0] == pytest.approx(10.0)


# ------------------------------------------------------------------ composition


def test_composition_effectiveness_then_bias_vs_bias_then_effectiveness():
    e = ActuatorFault(joint=1, start=1.0, effectiveness=0.5)
    b = ActuatorFault(joint=1, start=2.0, kind="bias", bias=1.0)
    assert delivered([e, b], 3.0)[0] == pytest.approx(0.5 * 2.0 + 1.0)
    assert delivered([b, e], 3.0)[0] == pytest.approx(0.5 * (2.0 + 1.0))
    assert delivered([e, b], 1.5)[0] == pytest.approx(1.0)  # only e active yet
    assert delivered([e, b], 0.5)[0] == pytest.approx(2.0)


def test_composition_stuck_latches_output_of_previous_faults():
    e = ActuatorFault(joint=1, start=0.0, effectiveness=0.5)
    s = ActuatorFault(joint=1, start=1.0, kind="stuck")
    rt = FaultRuntime(Scenario(faults=[e, s]))
    assert rt.delivered_torque(1.0, [4.0, 0.0])[0] == pytest.approx(2.0)
    assert rt.delivered_torque(2.0, [10.0, 0.0])[0] == pytest.approx(2.0)
    # a fault after a stuck one still acts on the locked torque
    b = ActuatorFault(joint=1, start=0.0, kind="bias", bias=0.25)
    rt = FaultRuntime(Scenario(faults=[s, b]))
    assert rt.delivered_torque(1.0, [4.0, 0.0])[0] == pytest.approx(4.25)
    assert rt.delivered_torque(2.0, [-9.0, 0.0])[0] == pytest.approx(4.25)


def test_faults_on_different_joints_are_independent():
    sc = Scenario(
        faults=[
            ActuatorFault(joint=1, start=0.0, kind="stuck"),
            ActuatorFault(joint=2, start=0.0, kind="stuck"),
        ]
    )
    rt = FaultRuntime(sc)
    np.testing.assert_array_equal(rt.delivered_torque(0.0, [1.0, 2.0]), [1.0, 2.0])
    np.testing.assert_array_equal(rt.delivered_torque(1.0, [5.0, 6.0]), [1.0, 2.0])


def test_runtime_returns_new_float_array():
    u = np.array([1.0, 2.0], dtype=np.float32)
    rt = FaultRuntime(Scenario())
    out = rt.delivered_torque(0.0, u)
    assert out.dtype == np.float64 and out.shape == (2,)
    out[0] = 99.0
    assert u[0] == 1.0
    assert FaultRuntime(Scenario()).delivered_torque(0.0, [1, 2]).tolist() == [1.0, 2.0]


@pytest.mark.parametrize(
    "u",
    [
        [1.0],
        [1.0, 2.0, 3.0],
        [[1.0, 2.0]],
        [np.nan, 0.0],
        [0.0, np.inf],
        "ab",
        None,
        [1.0, "x"],
        3.0,
    ],
)
def test_runtime_rejects_bad_torque(u):
    with pytest.raises(ValueError, match="u_commanded"):
        FaultRuntime(paper_case(1)).delivered_torque(6.0, u)


@pytest.mark.parametrize("t", [np.nan, np.inf, -np.inf, "1", None, True])
def test_runtime_rejects_bad_time(t):
    with pytest.raises(ValueError, match="t must"):
        FaultRuntime(paper_case(1)).delivered_torque(t, U)


def test_runtime_rejects_non_scenario():
    with pytest.raises(ValueError, match="Scenario"):
        FaultRuntime({"faults": []})


# ------------------------------------------------------------------ activity and contact loads


def test_fault_active():
    sc = paper_case(3)
    assert sc.fault_active(4.0).tolist() == [False, False]
    assert sc.fault_active(5.0).tolist() == [True, False]
    assert sc.fault_active(12.0).tolist() == [True, True]
    assert sc.fault_active(0.0).dtype == bool
    f = ActuatorFault(joint=2, start=1.0, end=2.0, kind="total_loss")
    assert Scenario(faults=[f]).fault_active(2.0).tolist() == [False, False]
    assert Scenario(faults=[f]).fault_active(1.5).tolist() == [False, True]


def test_contact_active_and_loads_paper_case_4():
    sc = paper_case(4)
    assert sc.contact_active(9.99).tolist() == [False, False]
    assert sc.contact_active(10.0).tolist() == [True, False]
    assert sc.contact_active(12.0).tolist() == [False, False]
    assert sc.contact_active(26.0).tolist() == [False, True]
    assert sc.contact_loads(5.0) == []
    (load,) = sc.contact_loads(11.0)
    assert load[0] == 1 and load[1] == pytest.approx(0.3)
    np.testing.assert_array_equal(load[2], [1.0, 1.0])
    (load,) = sc.contact_loads(25.0)
    assert load[0] == 2 and load[1] == pytest.approx(0.7)
    assert load[2].dtype == np.float64 and load[2].shape == (2,)
    assert sc.fault_active(11.0).tolist() == [False, False]


def test_contact_profiles():
    f = (2.0, -4.0)
    ramp = Contact(link=2, position=0.5, start=1.0, end=3.0, force=f, profile="ramp")
    np.testing.assert_allclose(ramp.force_at(2.0), [1.0, -2.0])  # midpoint = F/2
    np.testing.assert_allclose(ramp.force_at(1.0), [0.0, 0.0])
    np.testing.assert_allclose(ramp.force_at(2.5), [1.5, -3.0])
    np.testing.assert_allclose(ramp.force_at(3.0), [0.0, 0.0])
    np.testing.assert_allclose(ramp.force_at(0.5), [0.0, 0.0])

    pulse = Contact(link=2, position=0.5, start=1.0, end=3.0, force=f, profile="half_sine")
    np.testing.assert_allclose(pulse.force_at(2.0), f)  # peak at midpoint
    ts = np.linspace(1.0, 2.999, 2000)
    mags = [np.linalg.norm(pulse.force_at(t)) for t in ts]
    # |F sin| <= |F|: sin within 1 ulp of a value <= 1, the product and both norms' squares, sum
    # and square root (3 each) round it.
    assert max(mags) <= np.linalg.norm(f) * (1 + gamma(ELEMENTARY + 7))
    assert int(np.argmax(mags)) == pytest.approx(1000, abs=1)
    np.testing.assert_allclose(pulse.force_at(1.5), np.array(f) * math.sin(math.pi / 4))
    np.testing.assert_allclose(pulse.force_at(3.5), [0.0, 0.0])

    const = Contact(link=1, position=0.1, start=1.0, end=3.0, force=f)
    np.testing.assert_allclose(const.force_at(1.0), f)
    np.testing.assert_allclose(const.force_at(2.999), f)

    sc = Scenario(contacts=[ramp, pulse, const])
    loads = sc.contact_loads(2.0)
    assert [x[0] for x in loads] == [2, 2, 1]
    np.testing.assert_allclose(sum(x[2] for x in loads), [5.0, -10.0])
    assert sc.contact_active(2.0).tolist() == [True, True]


def test_contact_loads_arrays_are_fresh():
    sc = paper_case(4)
    a = sc.contact_loads(11.0)[0][2]
    a[:] = 0.0
    np.testing.assert_array_equal(sc.contact_loads(11.0)[0][2], [1.0, 1.0])


def test_onset_time():
    assert Scenario().onset_time() is None
    assert paper_case(3).onset_time() == 5.0
    assert paper_case(4).onset_time() == 10.0
    sc = Scenario(
        faults=[ActuatorFault(joint=1, start=7.0)],
        contacts=[Contact(link=1, position=0.1, start=3.0, end=4.0, force=(1, 0))],
    )
    assert sc.onset_time() == 3.0


@pytest.mark.parametrize("t", [np.nan, np.inf, "2", None])
def test_queries_reject_bad_time(t):
    sc = paper_case(4)
    for query in (sc.fault_active, sc.contact_active, sc.contact_loads):
        with pytest.raises(ValueError, match="t must"):
            query(t)


def test_validate_for_arm():
    paper_case(4).validate_for_arm((0.3, 0.7))
    with pytest.raises(ValueError, match="0.7"):
        paper_case(4).validate_for_arm((0.3, 0.69))
    with pytest.raises(ValueError, match=r"link 1"):
        paper_case(4).validate_for_arm((0.29, 0.7))
    Scenario().validate_for_arm((0.1, 0.1))
    for bad in [(0.3,), (0.0, 0.7), (0.3, -1.0), (0.3, np.nan), "ab", None, (0.3, "x")]:
        with pytest.raises(ValueError, match="link_lengths"):
            paper_case(4).validate_for_arm(bad)


# ------------------------------------------------------------------ paper cases


def test_paper_cases_contents():
    assert len(PAPER_CASES) == 4
    for k, sc in enumerate(PAPER_CASES, start=1):
        assert sc == paper_case(k)
        assert sc.name == f"paper_case_{k}"
    assert paper_case(1).faults == (ActuatorFault(joint=1, start=5.0, effectiveness=0.1),)
    assert paper_case(2).faults == (ActuatorFault(joint=2, start=5.0, effectiveness=0.1),)
    assert paper_case(3).faults == (
        ActuatorFault(joint=1, start=5.0, effectiveness=0.8),
        ActuatorFault(joint=2, start=10.0, effectiveness=0.8),
    )
    c1, c2 = paper_case(4).contacts
    assert (c1.link, c1.position, c1.start, c1.end, c1.force) == (1, 0.3, 10.0, 12.0, (1.0, 1.0))
    assert (c2.link, c2.position, c2.start, c2.end, c2.force) == (2, 0.7, 25.0, 27.0, (1.0, 1.0))
    assert not paper_case(4).faults and not paper_case(1).contacts
    for sc in PAPER_CASES:
        assert all(f.end is None for f in sc.faults)


@pytest.mark.parametrize("number", [0, 5, -1, 1.0, "1", True, None])
def test_paper_case_rejects(number):
    with pytest.raises(ValueError, match=repr(number).replace("(", r"\(").replace(")", r"\)")):
        paper_case(number)


# ------------------------------------------------------------------ serialization


def all_kinds_scenario():
    contacts = [
        Contact(link=1, position=0.2, start=1.0, end=2.0, force=(0.5, -1.0)),
        Contact(link=2, position=0.7, start=2.0, end=3.5, force=(0.0, 2.0), profile="ramp"),
        Contact(link=2, position=0.0, start=0.0, end=1e9, force=[-1, 3], profile="half_sine"),
    ]
    return Scenario(faults=ONE_OF_EACH + [ActuatorFault(joint=2, start=0.1)], contacts=contacts)


def test_round_trip_all_kinds():
    sc = all_kinds_scenario()
    assert {f.kind for f in sc.faults} == set(FAULT_KINDS)
    assert {c.profile for c in sc.contacts} == set(CONTACT_PROFILES)
    assert Scenario.from_dict(sc.to_dict()) == sc
    assert Scenario.from_json(sc.to_json()) == sc
    assert Scenario.from_json(sc.to_json()).to_json() == sc.to_json()
    for f in sc.faults:
        assert ActuatorFault.from_dict(f.to_dict()) == f
        assert ActuatorFault.from_dict(json.loads(json.dumps(f.to_dict()))) == f
    for c in sc.contacts:
        assert Contact.from_dict(c.to_dict()) == c


@pytest.mark.parametrize("sc", PAPER_CASES, ids=lambda s: s.name)
def test_round_trip_paper_cases(sc):
    assert Scenario.from_dict(sc.to_dict()) == sc
    assert Scenario.from_json(sc.to_json()) == sc


def test_round_trip_random():
    for sc in ScenarioDistribution().sample_many(100, seed=3):
        assert Scenario.from_json(sc.to_json()) == sc
        assert Scenario.from_dict(sc.to_dict()) == sc


def test_to_dict_is_plain_json():
    d = all_kinds_scenario().to_dict()
    assert json.loads(json.dumps(d)) == d
    assert set(d) == {"name", "faults", "contacts", "sensor_faults"}
    assert set(d["faults"][0]) == {f.name for f in dataclasses.fields(ActuatorFault)}
    assert isinstance(d["contacts"][0]["force"], list)


def test_from_dict_defaults_and_ints():
    f = ActuatorFault.from_dict({"joint": 1, "start": 5})
    assert f == ActuatorFault(joint=1, start=5.0)
    assert isinstance(f.start, float) and isinstance(f.effectiveness, float)
    assert Scenario.from_dict({}) == Scenario()
    c = Contact.from_dict({"link": 2, "position": 1, "start": 0, "end": 1, "force": [1, 0]})
    assert c.force == (1.0, 0.0) and isinstance(c.force[0], float)
    assert c.profile == "constant"


def test_numpy_scalars_are_normalized():
    f = ActuatorFault(joint=np.int64(2), start=np.float64(1.5), effectiveness=np.float32(0.5))
    assert type(f.joint) is int and type(f.start) is float and type(f.effectiveness) is float
    assert f == ActuatorFault(joint=2, start=1.5, effectiveness=0.5)
    c = Contact(link=np.int32(1), position=0.1, start=0, end=1, force=np.array([1.0, 2.0]))
    assert c.force == (1.0, 2.0) and type(c.force[0]) is float
    json.dumps(Scenario(faults=[f], contacts=[c]).to_dict())


def test_scenario_accepts_lists_and_dicts():
    sc = Scenario(
        faults=[{"joint": 1, "start": 5.0, "effectiveness": 0.1}],
        contacts=[paper_case(4).contacts[0].to_dict()],
        name="x",
    )
    assert isinstance(sc.faults, tuple) and isinstance(sc.contacts, tuple)
    assert sc.faults == paper_case(1).faults
    assert sc.contacts == paper_case(4).contacts[:1]
    hash(sc)
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.name = "y"  # type: ignore[misc]


# ------------------------------------------------------------------ rejection of bad input

F = {"joint": 1, "start": 1.0}


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"joint": 3}, "joint.*3"),
        ({"joint": 0}, "joint.*0"),
        ({"joint": 1.5}, "joint.*1.5"),
        ({"joint": 1.0}, "joint.*1.0"),
        ({"joint": True}, "joint.*True"),
        ({"joint": "1"}, "joint.*'1'"),
        ({"joint": None}, "joint.*None"),
        ({"start": -0.1}, "start.*-0.1"),
        ({"start": math.nan}, "start.*nan"),
        ({"start": math.inf}, "start.*inf"),
        ({"start": "5"}, "start.*'5'"),
        ({"start": None}, "start.*None"),
        ({"start": True}, "start.*True"),
        ({"start": 1 + 2j}, r"start.*\(1\+2j\)"),
        ({"kind": "broken"}, "kind.*'broken'"),
        ({"kind": "Effectiveness"}, "kind.*'Effectiveness'"),
        ({"kind": None}, "kind.*None"),
        ({"end": 1.0}, "end.*1.0"),
        ({"end": 0.5}, "end.*0.5"),
        ({"end": math.nan}, "end.*nan"),
        ({"end": math.inf}, "end.*inf"),
        ({"effectiveness": 1.5}, "effectiveness.*1.5"),
        ({"effectiveness": -0.1}, "effectiveness.*-0.1"),
        ({"effectiveness": math.nan}, "effectiveness.*nan"),
        ({"effectiveness": "0.5"}, "effectiveness.*'0.5'"),
        ({"kind": "bias"}, "bias.*0.0"),
        ({"kind": "bias", "bias": math.inf}, "bias.*inf"),
        ({"kind": "bias", "bias": 0.5, "effectiveness": 0.5}, "effectiveness.*0.5"),
        ({"kind": "bias", "bias": 0.5, "rate": 0.1}, "rate.*0.1"),
        ({"kind": "drift"}, "rate.*0.0"),
        ({"kind": "drift", "rate": math.nan}, "rate.*nan"),
        ({"kind": "drift", "rate": 0.1, "value": 1.0}, "value.*1.0"),
        ({"kind": "stuck", "value": math.nan}, "value.*nan"),
        ({"kind": "stuck", "value": "1"}, "value.*'1'"),
        ({"kind": "stuck", "bias": 0.2}, "bias.*0.2"),
        ({"kind": "total_loss", "effectiveness": 0.0}, "effectiveness.*0.0"),
        ({"kind": "total_loss", "period": 2.0}, "period.*2.0"),
        ({"kind": "effectiveness", "duty": 0.9}, "duty.*0.9"),
        ({"kind": "effectiveness", "value": 0.0}, "value.*0.0"),
        ({"kind": "intermittent", "period": 0.0}, "period.*0.0"),
        ({"kind": "intermittent", "period": -1.0}, "period.*-1.0"),
        ({"kind": "intermittent", "duty": 0.0}, "duty.*0.0"),
        ({"kind": "intermittent", "duty": 1.2}, "duty.*1.2"),
        ({"kind": "intermittent", "duty": math.nan}, "duty.*nan"),
        ({"kind": "intermittent", "effectiveness": 2.0}, "effectiveness.*2.0"),
        ({"kind": "intermittent", "bias": 0.1}, "bias.*0.1"),
    ],
)
def test_fault_rejects(kwargs, needle):
    with pytest.raises(ValueError, match=f"ActuatorFault.*{needle}"):
        ActuatorFault(**{**F, **kwargs})


def test_fault_error_message_format():
    with pytest.raises(ValueError, match=r"^ActuatorFault\.joint must be 1 or 2, got 3$"):
        ActuatorFault(joint=3, start=0.0)


C = {"link": 1, "position": 0.2, "start": 1.0, "end": 2.0, "force": (1.0, 1.0)}


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"link": 3}, "link.*3"),
        ({"link": 1.5}, "link.*1.5"),
        ({"link": True}, "link.*True"),
        ({"link": "2"}, "link.*'2'"),
        ({"position": -0.01}, "position.*-0.01"),
        ({"position": math.nan}, "position.*nan"),
        ({"position": math.inf}, "position.*inf"),
        ({"position": None}, "position.*None"),
        ({"start": -1.0}, "start.*-1.0"),
        ({"start": math.nan}, "start.*nan"),
        ({"end": 1.0}, "end.*1.0"),
        ({"end": 0.0}, "end.*0.0"),
        ({"end": math.inf}, "end.*inf"),
        ({"end": None}, "end.*None"),
        ({"force": (1.0,)}, r"force.*\(1.0,\)"),
        ({"force": (1.0, 2.0, 3.0)}, r"force.*\(1.0, 2.0, 3.0\)"),
        ({"force": (0.0, 0.0)}, r"force.*\(0.0, 0.0\)"),
        ({"force": (math.nan, 1.0)}, r"force\[0\].*nan"),
        ({"force": (1.0, math.inf)}, r"force\[1\].*inf"),
        ({"force": (1.0, "2")}, r"force\[1\].*'2'"),
        ({"force": (True, 1.0)}, r"force\[0\].*True"),
        ({"force": "ab"}, "force.*'ab'"),
        ({"force": 1.0}, "force.*1.0"),
        ({"force": None}, "force.*None"),
        ({"force": {"x": 1, "y": 2}}, "force.*'x'"),
        ({"profile": "square"}, "profile.*'square'"),
        ({"profile": None}, "profile.*None"),
    ],
)
def test_contact_rejects(kwargs, needle):
    with pytest.raises(ValueError, match=f"Contact.*{needle}"):
        Contact(**{**C, **kwargs})


@pytest.mark.parametrize(
    ("d", "needle"),
    [
        ({"joint": 1, "start": 1.0, "severity": 2}, "severity"),
        ({"joint": 1, "start": 1.0, "Joint": 2, "x": 0}, r"\['Joint', 'x'\]"),
        ({"joint": 1}, "start"),
        ({"start": 1.0}, "joint"),
        ({}, "joint"),
        ([("joint", 1), ("start", 1.0)], "mapping"),
        ("joint=1", "mapping"),
        (None, "mapping"),
        ({"joint": 1, "start": "5"}, "'5'"),
    ],
)
def test_fault_from_dict_rejects(d, needle):
    with pytest.raises(ValueError, match=needle):
        ActuatorFault.from_dict(d)


@pytest.mark.parametrize(
    ("d", "needle"),
    [
        ({**C, "force": [1, 1], "normal": [0, 1]}, "normal"),
        ({"link": 1, "position": 0.2, "start": 1.0, "end": 2.0}, "force"),
        ({"link": 1, "position": 0.2, "start": 1.0, "force": [1, 1]}, "end"),
        ([1, 2], "mapping"),
    ],
)
def test_contact_from_dict_rejects(d, needle):
    with pytest.raises(ValueError, match=needle):
        Contact.from_dict(d)


@pytest.mark.parametrize(
    ("d", "needle"),
    [
        ({"faults": [], "extra": 1}, "extra"),
        ({"fault": []}, "fault"),
        ({"faults": None}, "faults.*None"),
        ({"faults": "abc"}, "faults.*'abc'"),
        ({"faults": {"joint": 1, "start": 1.0}}, "faults"),
        ({"faults": [1]}, r"faults\[0\].*1"),
        ({"faults": [{"joint": 3, "start": 1.0}]}, r"faults\[0\].*joint.*3"),
        ({"faults": [{"joint": 1, "start": 1.0, "bad": 0}]}, r"faults\[0\].*bad"),
        ({"contacts": [{"link": 1}]}, r"contacts\[0\].*missing"),
        ({"contacts": [paper_case(4).contacts[0]], "name": 5}, "name.*5"),
        ({"contacts": [ActuatorFault(joint=1, start=0.0)]}, r"contacts\[0\].*ActuatorFault"),
        ([], "mapping"),
    ],
)
def test_scenario_from_dict_rejects(d, needle):
    with pytest.raises(ValueError, match=needle):
        Scenario.from_dict(d)


@pytest.mark.parametrize(
    "s",
    [
        "",
        "{",
        "[]",
        "null",
        '{"faults": [{"joint": 1, "start": NaN}]}',
        '{"faults": [{"joint": 1, "start": Infinity}]}',
        '{"faults": [{"joint": 1.5, "start": 1}]}',
        '{"faults": [{"joint": true, "start": 1}]}',
        '{"contacts": [{"link": 1, "position": 0.1, "start": 0, "end": 1, "force": [1]}]}',
        b"\xff",
        5,
        None,
    ],
)
def test_from_json_rejects(s):
    with pytest.raises(ValueError):
        Scenario.from_json(s)


def test_scenario_constructor_rejects():
    with pytest.raises(ValueError, match="faults"):
        Scenario(faults=ActuatorFault(joint=1, start=0.0))  # not wrapped in a list
    with pytest.raises(ValueError, match="contacts"):
        Scenario(contacts=[{"link": 1}])
    with pytest.raises(ValueError, match="name"):
        Scenario(name=None)


# ------------------------------------------------------------------ random scenarios


def test_distribution_reproducible():
    dist = ScenarioDistribution()
    a = dist.sample_many(50, seed=7)
    dist.sample(np.random.default_rng(1))  # unrelated calls do not change later results
    b = dist.sample_many(50, seed=7)
    assert a == b
    assert dist.sample_many(10, seed=7) == a[:10]
    assert dist.sample_many(50, seed=8) != a
    assert dist.sample(123) == dist.sample(123)
    assert dist.sample(np.random.default_rng(5)) == dist.sample(np.random.default_rng(5))
    assert dist.sample_many(0, seed=1) == []


def test_distribution_samples_valid_and_cover():
    dist = ScenarioDistribution()
    samples = dist.sample_many(200, seed=0)
    kinds, profiles, joints, links = set(), set(), set(), set()
    n_empty = n_permanent = n_ended = 0
    for sc in samples:
        sc.validate_for_arm(dist.link_lengths)
        assert Scenario.from_json(sc.to_json()) == sc
        assert len(sc.faults) <= dist.max_faults and len(sc.contacts) <= dist.max_contacts
        n_empty += not sc.faults and not sc.contacts
        for f in sc.faults:
            kinds.add(f.kind)
            joints.add(f.joint)
            assert dist.earliest_onset <= f.start <= 0.8 * dist.duration
            if f.end is None:
                n_permanent += 1
            else:
                n_ended += 1
            if f.kind in ("effectiveness", "intermittent"):
                assert 0.0 <= f.effectiveness <= 0.9
            if f.kind == "bias":
                assert 0.2 <= abs(f.bias) <= 1.5
            if f.kind == "drift":
                assert 0.05 <= abs(f.rate) <= 0.5
        for c in sc.contacts:
            profiles.add(c.profile)
            links.add(c.link)
            length = dist.link_lengths[c.link - 1]
            assert 0.05 * length < c.position <= length
            assert dist.earliest_onset <= c.start <= 0.8 * dist.duration
            assert 0.2 <= c.end - c.start <= 3.0
            assert 0.5 <= math.hypot(*c.force) <= 3.0
        # the runtime and the queries accept every sample
        rt = FaultRuntime(sc)
        for t in np.linspace(0.0, dist.duration, 31):
            assert np.isfinite(rt.delivered_torque(t, U)).all()
            sc.fault_active(t)
            sc.contact_loads(t)
    assert kinds == set(FAULT_KINDS)
    assert profiles == set(CONTACT_PROFILES)
    assert joints == {1, 2} and links == {1, 2}
    assert 5 <= n_empty <= 45  # p_fault_free = 0.1
    assert n_permanent > 0 and n_ended > 0


def test_distribution_restricted_kinds():
    dist = ScenarioDistribution(
        fault_kinds=["stuck"], max_contacts=0, p_fault_free=0.0, contact_profiles=[]
    )
    assert dist.fault_kinds == ("stuck",)
    for sc in dist.sample_many(30, seed=1):
        assert sc.faults and not sc.contacts
        assert all(f.kind == "stuck" and f.value is None for f in sc.faults)
    empty = ScenarioDistribution(max_faults=0, max_contacts=0)
    assert all(sc == Scenario(name=sc.name) for sc in empty.sample_many(5, seed=0))


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"duration": 0.0}, "duration.*0.0"),
        ({"duration": math.nan}, "duration.*nan"),
        ({"link_lengths": (0.3,)}, "link_lengths"),
        ({"link_lengths": (0.3, -0.7)}, "link_lengths"),
        ({"max_faults": -1}, "max_faults.*-1"),
        ({"max_faults": 1.5}, "max_faults.*1.5"),
        ({"max_contacts": True}, "max_contacts.*True"),
        ({"fault_kinds": ("bias", "oops")}, "fault_kinds.*'oops'"),
        ({"fault_kinds": ()}, r"fault_kinds.*\(\)"),
        ({"fault_kinds": "bias"}, "fault_kinds.*'bias'"),
        ({"fault_kinds": ("bias", "bias")}, "fault_kinds.*duplicates"),
        ({"contact_profiles": ("square",)}, "contact_profiles.*'square'"),
        ({"p_fault_free": 1.5}, "p_fault_free.*1.5"),
        ({"p_fault_free": -0.1}, "p_fault_free.*-0.1"),
        ({"p_fault_free": math.nan}, "p_fault_free.*nan"),
        ({"p_permanent": 2}, "p_permanent.*2"),
        ({"earliest_onset": -1.0}, "earliest_onset.*-1.0"),
        ({"earliest_onset": 25.0}, "earliest_onset.*25.0"),
        ({"effectiveness_range": (0.9, 0.1)}, r"effectiveness_range.*\(0.9, 0.1\)"),
        ({"effectiveness_range": (0.1, 1.2)}, r"effectiveness_range.*\(0.1, 1.2\)"),
        ({"effectiveness_range": (-0.1, 0.5)}, r"effectiveness_range.*\(-0.1, 0.5\)"),
        ({"bias_range": (0.0, 1.0)}, r"bias_range.*\(0.0, 1.0\)"),
        ({"bias_range": (1.0,)}, r"bias_range.*\(1.0,\)"),
        ({"bias_range": (0.1, math.inf)}, r"bias_range\[1\].*inf"),
        ({"drift_rate_range": (0.5, 0.05)}, "drift_rate_range"),
        ({"force_range": (-1.0, 1.0)}, "force_range"),
        ({"contact_duration_range": (0.0, 1.0)}, "contact_duration_range"),
        ({"fault_duration_range": "ab"}, "fault_duration_range"),
        ({"intermittent_duty_range": (0.5, 1.5)}, "intermittent_duty_range"),
        ({"intermittent_period_range": (0.0, 1.0)}, "intermittent_period_range"),
    ],
)
def test_distribution_rejects(kwargs, needle):
    with pytest.raises(ValueError, match=f"ScenarioDistribution.*{needle}"):
        ScenarioDistribution(**kwargs)


@pytest.mark.parametrize(
    ("n", "seed", "needle"),
    [(-1, 0, "n.*-1"), (1.5, 0, "n.*1.5"), (2, -3, "seed.*-3"), (2, "x", "seed.*'x'")],
)
def test_sample_many_rejects(n, seed, needle):
    with pytest.raises(ValueError, match=needle):
        ScenarioDistribution().sample_many(n, seed)


@pytest.mark.parametrize("rng", ["seed", 1.5, -1, True])
def test_sample_rejects_bad_rng(rng):
    with pytest.raises(ValueError, match="rng"):
        ScenarioDistribution().sample(rng)


def test_distribution_lists_become_tuples():
    d = ScenarioDistribution(link_lengths=[0.4, 0.6], bias_range=[1, 2])
    assert d.link_lengths == (0.4, 0.6) and d.bias_range == (1.0, 2.0)
    hash(d)
