"""A person's mistakes (hyperparameter files, flags, arguments) end in one line naming the value."""

import re
import sys

import gymnasium as gym
import numpy as np
import pytest
import yaml
from helpers import run_cli

from flexarm_gym.agents.experiments import train
from flexarm_gym.agents.experiments.train import check_hyperparams, load_hyperparams
from flexarm_gym.agents.pd import PDController
from flexarm_gym.wrappers import ResidualMonitor


def _train_cli(argv, monkeypatch, capsys):
    return run_cli(train, argv, monkeypatch, capsys, "flexarm-train")


BAD_ENTRIES = [
    ({"n_envs": -1}, "n_envs must be an int in"),
    ({"learning_rate": "abc"}, "learning_rate must be a number in"),
    ({"learnin_rate": 0.001}, "unknown keys ['learnin_rate']"),
    ({"n_steps": 0}, "n_steps must be an int in"),
    ({"n_steps": 1, "n_envs": 1, "batch_size": 2}, "n_steps * n_envs = 1"),
    ({"batch_size": 10**6}, "at least batch_size"),
    ({"gamma": True}, "gamma must be a number in"),
    ({"vector_env": "yes"}, "vector_env must be true or false"),
    ({"policy_kwargs": {"net_arch": [64, "64"]}}, "net_arch'][1] must be an int"),
    ({"policy_kwargs": {"activation": "relu"}}, "unknown keys ['activation']"),
    ({"n_timesteps": 1e5}, "n_timesteps must be an int"),
]


@pytest.mark.parametrize("change, message", BAD_ENTRIES, ids=lambda x: str(x)[:40])
def test_a_bad_hyperparameter_is_refused_in_one_line_before_sb3(
    tmp_path, monkeypatch, capsys, change, message
):
    entry = {**load_hyperparams("ppo", "blind"), **change}
    path = tmp_path / "h.yml"
    path.write_text(yaml.safe_dump({"Flexarm-v0-blind": entry}))
    argv = ["--algo", "ppo", "--flavour", "blind", "--out", str(tmp_path / "o"),
            "--hyperparams", str(path), "--no-progress"]  # fmt: skip
    status, err = _train_cli(argv, monkeypatch, capsys)
    assert status == 2 and len(err) == 1 and message in err[0], err
    assert "Traceback" not in err[0] and not (tmp_path / "o").exists()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_the_shipped_hyperparameters_pass_their_checks(algo):
    from flexarm_gym.agents.learned import FLAVOURS

    for flavour in FLAVOURS:
        check_hyperparams(algo, load_hyperparams(algo, flavour))


def test_sac_entropy_coefficients(tmp_path):
    for good in ("auto", "auto_0.1", 0.2):
        check_hyperparams("sac", {"ent_coef": good})
    for bad in ("auto_x", "0.1", -1.0, True):
        with pytest.raises(ValueError, match="ent_coef"):
            check_hyperparams("sac", {"ent_coef": bad})
    with pytest.raises(ValueError, match=r"unknown keys \['n_epochs'\]"):
        check_hyperparams("sac", {"n_epochs": 3})  # PPO's, not SAC's


# --------------------------------------------- numbers only, through the validation layer

NOT_NUMBERS = ["0.01", b"1", True, [True, 0.5], ["3", "1"], [True, True], None, [1.0, float("nan")]]


@pytest.fixture(scope="module")
def env():
    import gymnasium as gym

    import flexarm_gym  # noqa: F401  (registers Flexarm-v0)

    made = gym.make("Flexarm-v0")
    yield made
    made.close()


@pytest.mark.parametrize("value", NOT_NUMBERS, ids=repr)
def test_a_threshold_that_is_not_numbers_is_refused(env, value):
    from flexarm_gym.wrappers import ResidualMonitor

    with pytest.raises(ValueError, match="threshold must be one or two positive finite numbers"):
        ResidualMonitor(env, threshold=value)


@pytest.mark.parametrize("key", ["process_noise", "disturbance_std"])
@pytest.mark.parametrize("value", ["1", True, [True, 1.0], b"1"], ids=repr)
def test_observer_noise_settings_that_are_not_numbers_are_refused(env, key, value):
    from flexarm_gym.wrappers import ResidualMonitor

    with pytest.raises(ValueError, match=f"{key} must be one or"):
        ResidualMonitor(env, state_source="observer", observer={key: value})


@pytest.mark.parametrize("value", [["3", "1"], [True, 1.0], "31", 3.0], ids=repr)
def test_pd_gains_that_are_not_two_numbers_are_refused(env, value):
    from flexarm_gym.agents.pd import PDController

    with pytest.raises(ValueError, match="kp must be two finite gains"):
        PDController(env, kp=value)


@pytest.mark.parametrize(
    "spec, message",
    [({"kp": ["3", "1"]}, "kp must be two finite gains"),
     ({"correction_limit": [True, True]}, "correction_limit must be two positive numbers")],
)  # fmt: skip
def test_the_inner_pd_loop_refuses_what_is_not_numbers(spec, message):
    from flexarm_gym.sim.control import TwoRateLoop

    with pytest.raises(ValueError, match=message):
        TwoRateLoop.from_args(**spec)


@pytest.mark.parametrize(
    "call, name",
    [(lambda env: env.step([True, 0]), "action"),
     (lambda env: gym.make("Flexarm-v0", torque_limit=[True, 2]), "torque_limit"),
     (lambda env: ResidualMonitor(env, threshold=[True, 1]), "threshold"),
     (lambda env: PDController(env, kp=[True, 3]), "kp")],
    ids=["action", "torque_limit", "threshold", "kp"],
)  # fmt: skip
def test_a_bool_among_ints_is_not_a_number(env, call, name):
    # numpy converts [True, 2] to the ints [1, 2] (not floats): the entries are checked too.
    env.reset(seed=0)
    with pytest.raises(ValueError, match=name):
        call(env)


def test_numbers_still_pass(env):
    from flexarm_gym.agents.pd import PDController
    from flexarm_gym.monitor.residual import joint_thresholds

    assert list(joint_thresholds(0.5)) == [0.5, 0.5]
    assert list(joint_thresholds([0.1, 0.2])) == [0.1, 0.2]
    assert list(PDController(env, kp=(3, 1)).kp) == [3.0, 1.0]


# ------------------------------------------------------------------ sizes and flag checks

SIZES = [
    ("compare", "flexarm-compare", ["--reps", "10000000000"], "--reps: must be at most"),
    ("compare", "flexarm-compare", ["--random", "10000000000000"], "--random: must be at most"),
    ("compare", "flexarm-compare", ["--jobs", "100000"], "--jobs: must be at most 256"),
    ("compare", "flexarm-compare", ["--jobs", "100", "--oversubscribe", "--jobs", "300"],
     "--jobs: must be at most 256"),
    ("calibrate_thresholds", "flexarm-calibrate", ["--episodes", "1e10"], "--episodes"),
    ("calibrate_thresholds", "flexarm-calibrate", ["--episodes", "10000000"], "at most"),
    ("calibrate_thresholds", "flexarm-calibrate", ["--random", "10000000000000"], "at most"),
    ("case_studies", "flexarm-case-studies", ["--draws", "100000000000"], "--draws"),
    ("case_studies", "flexarm-case-studies", ["--memory", "0.5"], "needs --identification"),
]  # fmt: skip


@pytest.mark.parametrize("script, name, argv, message", SIZES, ids=lambda x: str(x)[:30])
def test_sizes_beyond_the_machine_are_refused_when_parsed(
    tmp_path, monkeypatch, capsys, script, name, argv, message
):
    from helpers import load_script

    module = load_script(script)
    out = tmp_path / "out"
    monkeypatch.setattr(sys, "argv", [name, "--out", str(out), *argv])
    with pytest.raises(SystemExit) as stop:
        module.cli()
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2 and len(err) == 1 and message in err[0], err
    assert not out.exists()  # refused before anything was written


def test_more_workers_than_cores_need_oversubscribe(monkeypatch, capsys):
    import os

    from flexarm_gym.agents.experiments import cli

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    parser = cli.parser("p")
    cli.add_jobs(parser, default=4)
    with pytest.raises(SystemExit):
        parser.parse_args(["--jobs", "3"])
    assert "3 workers on 2 cores" in capsys.readouterr().err
    assert parser.parse_args(["--jobs", "3", "--oversubscribe"]).jobs == 3
    assert parser.parse_args(["--jobs", "2"]).jobs == 2
    assert parser.parse_args([]).jobs == 2  # a default beyond the cores: all of them


# ------------------------------------------------------------- physically meaningful models


def _min_eigenvalue(model, theta2, delta):
    q = np.zeros((theta2.size, model.nq))
    q[:, 1] = theta2
    q[:, 2:] = delta
    return np.linalg.eigvalsh(model.mass_matrix(q)).min(axis=-1)


def test_the_coupling_margin_is_a_sufficient_check_against_dense_sampling():
    from flexarm_gym.dynamics.model import FlexarmModel

    rng = np.random.default_rng(0)
    theta2 = np.linspace(-np.pi, np.pi, 721)
    checked = 0
    for _ in range(200):  # random constants around the published ones
        kw = {
            "J1t": 0.447 * rng.uniform(0.3, 2.0), "J2t": 0.303 * rng.uniform(0.3, 2.0),
            "h3": 0.195 * rng.uniform(-2.0, 2.0), "h": tuple(np.array([0.336, 0.126])
                                                         * rng.uniform(0.2, 2.0, 2)),
        }  # fmt: skip
        try:
            model = FlexarmModel(**kw)
        except ValueError as err:
            assert "not positive definite" in str(err)
            # Refused: the undeflected arm's M is indeed not definite at some theta2 (exact).
            indefinite = FlexarmModel(**kw, check_definite=False)
            assert _min_eigenvalue(indefinite, theta2, np.zeros(2)).min() <= 1e-12
            continue
        checked += 1
        margin = model.coupling_margin()
        h = np.array(model.h)
        # Modal coordinates with |h . delta| just under the margin, at every theta2: definite.
        for _ in range(5):
            direction = rng.normal(size=2)
            delta = direction * (0.999 * margin / abs(h @ direction))
            assert _min_eigenvalue(model, theta2, np.broadcast_to(delta, (721, 2))).min() > 0
        assert _min_eigenvalue(model, theta2, np.zeros(2)).min() > 0
    assert checked > 50


@pytest.mark.parametrize(
    "make, message",
    [(lambda M: M(h=(1000, 1000), J1t=1e-9, h3=1000), "not positive definite"),
     (lambda M: M(beam="x"), "beam must be BeamModes or None"),
     (lambda M: M.from_beam(l1=1e308), "from_beam: l1 must be a number in (0, 1000]"),
     (lambda M: M.from_beam(l2=1e-300), "l2=1e-300"),
     (lambda M: M.from_beam(rho=1e308), "not finite"),
     (lambda M: M(omega=(1e200, 1.0)), "omega^2 is not finite")],
)  # fmt: skip
def test_meaningless_models_are_refused_by_name(make, message):
    from flexarm_gym.dynamics.model import FlexarmModel

    with pytest.raises(ValueError, match=re.escape(message)):
        make(FlexarmModel)
