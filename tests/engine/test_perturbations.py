"""Perturbations: the string form, input validation, and that each one changes the simulator."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from gppo.envs import NOMINAL, EnvSpec, make_env, make_vector_env, parse_perturbation
from gppo.envs.perturbations import FrictionScale, Gravity, MassScale, Perturbation
from gppo.errors import NumericalError, UsageError

# ---------------------------------------------------------------------------------------------
# String form
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "canonical"),
    [
        ("gravity=0.5", "gravity=0.5"),
        ("gravity=moon", "gravity=moon"),
        ("gravity=[0,0,-1.62]", "gravity=[0,0,-1.62]"),
        ("gravity=[0.0, 0.0, -1.62]", "gravity=[0,0,-1.62]"),
        ("mass=1.2", "mass=1.2"),
        ("friction=0.8", "friction=0.8"),
        ("mass=2.0", "mass=2"),
        ("mass=0.00001", "mass=1e-05"),
        ("nominal", "nominal"),
        ("", "nominal"),
        ("friction=0.8,gravity=0.5", "gravity=0.5,friction=0.8"),
        ("friction=0.8,mass=1.2,gravity=moon", "gravity=moon,mass=1.2,friction=0.8"),
        ("mass=1.2, gravity=[0,0,-1]", "gravity=[0,0,-1],mass=1.2"),
        ("gravity=[1,0,-9],friction=2", "gravity=[1,0,-9],friction=2"),
    ],
)
def test_parse_str_round_trip(text: str, canonical: str) -> None:
    """str() gives the canonical order gravity, mass, friction, and parsing it gives p back."""
    p = parse_perturbation(text)
    assert str(p) == canonical
    again = parse_perturbation(str(p))
    assert again == p
    assert hash(again) == hash(p)


def test_parsed_values() -> None:
    """The parsed items carry the numbers written."""
    p = parse_perturbation("friction=0.8,mass=1.2,gravity=[0,0,-1.62]")
    assert p.items == (Gravity(vector=(0.0, 0.0, -1.62)), MassScale(1.2), FrictionScale(0.8))
    assert parse_perturbation("gravity=moon").get(Gravity) == Gravity(
        vector=(0.0, 0.0, -1.62), name="moon"
    )
    assert parse_perturbation("gravity=0.5").get(Gravity) == Gravity(scale=0.5)


def test_nominal() -> None:
    """'nominal' is the empty perturbation and prints as such."""
    for text in ("nominal", "none", "", "  nominal "):
        assert parse_perturbation(text) == NOMINAL
    assert NOMINAL.is_nominal
    assert str(NOMINAL) == "nominal"
    assert not parse_perturbation("mass=1.2").is_nominal


def test_direct_construction_is_sorted() -> None:
    """Items given out of order are stored in canonical order, so equal things compare equal."""
    a = Perturbation((FrictionScale(0.8), Gravity(scale=0.5)))
    b = Perturbation((Gravity(scale=0.5), FrictionScale(0.8)))
    assert a == b
    assert str(a) == "gravity=0.5,friction=0.8"


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("gravity=-0.5", "positive"),
        ("gravity=0", "positive"),
        ("mass=0", "positive"),
        ("mass=-1.2", "positive"),
        ("friction=0", "positive"),
        ("mass=nan", "positive"),
        ("friction=inf", "positive"),
        ("gravity=nan", "nan"),
        ("gravity=[0,-1]", "3 components"),
        ("gravity=[0,0,-1,2]", "3 components"),
        ("gravity=[0,0,nan]", "finite"),
        ("gravity=[a,b,c]", "number"),
        ("mass=heavy", "not a number"),
        ("friction=1.2.3", "not a number"),
        ("wind=2", "unknown kind 'wind'"),
        ("gravity=jupiter", "moon"),
        ("gravity", "key=value"),
        ("mass=", "key=value"),
        ("gravity=0.5,gravity=2", "at most once"),
        ("mass=1.2,friction=1,mass=2", "at most once"),
    ],
)
def test_invalid_inputs_raise_usage_error(text: str, fragment: str) -> None:
    """Bad input is a UsageError whose one-line message quotes the input and says what is wrong."""
    with pytest.raises(UsageError) as info:
        parse_perturbation(text)
    message = str(info.value)
    assert fragment in message
    assert "\n" not in message


def test_unknown_kind_lists_known_kinds() -> None:
    """The message for an unknown kind says which kinds exist."""
    with pytest.raises(UsageError, match=r"gravity, mass, friction"):
        parse_perturbation("wind=2")


# ---------------------------------------------------------------------------------------------
# Effect on MuJoCo models
# ---------------------------------------------------------------------------------------------


def _model(env: gym.Env[Any, Any]) -> Any:
    return env.unwrapped.model  # type: ignore[attr-defined]


@pytest.fixture
def walker_nominal() -> Iterator[gym.Env[Any, Any]]:
    """A nominal Walker2d-v5, closed afterwards."""
    env = make_env("Walker2d-v5")
    yield env
    env.close()


def test_gravity_scale_changes_model(walker_nominal: gym.Env[Any, Any]) -> None:
    """gravity=0.5 halves the gravity vector and touches nothing else."""
    env = make_env("Walker2d-v5", parse_perturbation("gravity=0.5"))
    try:
        nominal, model = _model(walker_nominal), _model(env)
        np.testing.assert_allclose(nominal.opt.gravity, [0.0, 0.0, -9.81])
        np.testing.assert_allclose(model.opt.gravity, [0.0, 0.0, -4.905])
        np.testing.assert_array_equal(model.body_mass, nominal.body_mass)
        np.testing.assert_array_equal(model.geom_friction, nominal.geom_friction)
    finally:
        env.close()


@pytest.mark.parametrize("text", ["gravity=moon", "gravity=[0,0,-1.62]"])
def test_gravity_vector_changes_model(text: str) -> None:
    """A named or explicit vector is set as written."""
    env = make_env("Hopper-v5", parse_perturbation(text))
    try:
        np.testing.assert_allclose(_model(env).opt.gravity, [0.0, 0.0, -1.62])
    finally:
        env.close()


def test_mass_scales_mass_and_inertia(walker_nominal: gym.Env[Any, Any]) -> None:
    """mass=1.2 multiplies every body's mass and inertia, and leaves gravity alone."""
    env = make_env("Walker2d-v5", parse_perturbation("mass=1.2"))
    try:
        nominal, model = _model(walker_nominal), _model(env)
        assert nominal.body_mass.sum() > 0
        np.testing.assert_allclose(model.body_mass, 1.2 * nominal.body_mass)
        np.testing.assert_allclose(model.body_inertia, 1.2 * nominal.body_inertia)
        np.testing.assert_allclose(model.opt.gravity, nominal.opt.gravity)
    finally:
        env.close()


def test_friction_scales_geom_friction(walker_nominal: gym.Env[Any, Any]) -> None:
    """friction=0.8 multiplies every geom's friction coefficients."""
    env = make_env("Walker2d-v5", parse_perturbation("friction=0.8"))
    try:
        nominal, model = _model(walker_nominal), _model(env)
        assert nominal.geom_friction.sum() > 0
        np.testing.assert_allclose(model.geom_friction, 0.8 * nominal.geom_friction)
        np.testing.assert_array_equal(model.body_mass, nominal.body_mass)
    finally:
        env.close()


def test_composite_applies_every_item(walker_nominal: gym.Env[Any, Any]) -> None:
    """All three kinds at once, written out of order."""
    env = make_env("Walker2d-v5", parse_perturbation("friction=0.8,mass=1.2,gravity=0.5"))
    try:
        nominal, model = _model(walker_nominal), _model(env)
        np.testing.assert_allclose(model.opt.gravity, 0.5 * nominal.opt.gravity)
        np.testing.assert_allclose(model.body_mass, 1.2 * nominal.body_mass)
        np.testing.assert_allclose(model.geom_friction, 0.8 * nominal.geom_friction)
    finally:
        env.close()


def test_perturbing_one_env_leaves_new_nominal_envs_alone() -> None:
    """The edit is to that env's own model, not to anything shared by later envs."""
    make_env("Hopper-v5", parse_perturbation("gravity=0.5,mass=2,friction=3")).close()
    env = make_env("Hopper-v5")
    try:
        np.testing.assert_allclose(_model(env).opt.gravity, [0.0, 0.0, -9.81])
    finally:
        env.close()


def test_vector_env_perturbs_every_copy() -> None:
    """make_vector_env applies the spec's perturbation to each sub-env."""
    envs = make_vector_env(EnvSpec("Hopper-v5", parse_perturbation("gravity=0.5"), num_envs=2))
    try:
        for sub in envs.unwrapped.envs:  # type: ignore[attr-defined]
            np.testing.assert_allclose(_model(sub).opt.gravity, [0.0, 0.0, -4.905])
    finally:
        envs.close()


def _free_fall(perturbation: str, steps: int) -> tuple[float, float, int]:
    """Drop Hopper-v5 from its initial pose at rest; return (root z velocity, z drop, contacts).

    From the initial pose the foot is a few centimetres above the floor, so for the first few
    control steps nothing touches: every body falls freely and the root's vertical velocity is
    exactly ``-g * t``.
    """
    env = make_env("Hopper-v5", parse_perturbation(perturbation))
    try:
        env.reset(seed=0)
        u = env.unwrapped
        u.set_state(u.init_qpos.copy(), np.zeros(u.model.nv))  # type: ignore[attr-defined]
        z0 = float(u.data.qpos[1])  # type: ignore[attr-defined]
        for _ in range(steps):
            env.step(np.zeros(env.action_space.shape, dtype=np.float32))
        data = u.data  # type: ignore[attr-defined]
        return float(data.qvel[1]), z0 - float(data.qpos[1]), int(data.ncon)
    finally:
        env.close()


def test_gravity_half_falls_at_half_the_rate() -> None:
    """Free fall before ground contact: v_z = -g t, and the drop scales with g."""
    steps, dt = 5, 0.008  # Hopper-v5: frame_skip 4 x timestep 0.002
    v_nom, drop_nom, contacts_nom = _free_fall("nominal", steps)
    v_half, drop_half, contacts_half = _free_fall("gravity=0.5", steps)
    assert contacts_nom == contacts_half == 0  # still in the air: the test is about gravity only
    assert v_nom == pytest.approx(-9.81 * steps * dt, rel=1e-6)
    assert v_half == pytest.approx(-4.905 * steps * dt, rel=1e-6)
    assert drop_nom > 0
    assert drop_half == pytest.approx(0.5 * drop_nom, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Pendulum-v1: gravity through the constructor, nothing else
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "g"),
    [
        ("nominal", 10.0),
        ("gravity=0.5", 5.0),
        ("gravity=moon", 1.62),
        ("gravity=[0,0,-1.62]", 1.62),
        ("gravity=[0,0,1.62]", -1.62),  # pointing up: kept up, not turned into downward g
    ],
)
def test_pendulum_gravity_goes_to_g(text: str, g: float) -> None:
    """Pendulum-v1 takes gravity as its ``g`` argument (default 10)."""
    env = make_env("Pendulum-v1", parse_perturbation(text))
    try:
        assert env.unwrapped.g == pytest.approx(g)  # type: ignore[attr-defined]
    finally:
        env.close()


def test_pendulum_refuses_a_gravity_vector_it_cannot_represent() -> None:
    with pytest.raises(UsageError, match="Pendulum-v1 takes gravity along its vertical only"):
        make_env("Pendulum-v1", parse_perturbation("gravity=[1,0,-9.81]"))


def test_pendulum_gravity_changes_dynamics() -> None:
    """With zero torque the change in angular velocity over one step is proportional to g."""
    dthdot = {}
    for text in ("nominal", "gravity=0.5"):
        env = make_env("Pendulum-v1", parse_perturbation(text))
        try:
            obs, _ = env.reset(seed=0)
            nxt, *_ = env.step(np.zeros(1, dtype=np.float32))
            dthdot[text] = float(nxt[2] - obs[2])
        finally:
            env.close()
    assert dthdot["nominal"] != 0
    assert dthdot["gravity=0.5"] == pytest.approx(0.5 * dthdot["nominal"], rel=1e-4)


@pytest.mark.parametrize("text", ["mass=1.2", "friction=0.8", "gravity=0.5,mass=1.2"])
def test_pendulum_rejects_mujoco_only_perturbations(text: str) -> None:
    """mass and friction need a MuJoCo model: a UsageError that names the env and the item."""
    with pytest.raises(UsageError) as info:
        make_env("Pendulum-v1", parse_perturbation(text))
    message = str(info.value)
    assert "Pendulum-v1" in message
    assert ("mass" in message) or ("friction" in message)


def test_env_without_gravity_parameter_rejects_gravity() -> None:
    """A non-MuJoCo env that takes no gravity argument cannot be given gravity=..."""
    with pytest.raises(UsageError, match="MountainCarContinuous-v0"):
        make_env("MountainCarContinuous-v0", parse_perturbation("gravity=0.5"))


def test_vector_env_rejects_bad_perturbation_in_this_process() -> None:
    """make_vector_env validates before building sub-envs, with the same UsageError."""
    with pytest.raises(UsageError, match="Pendulum-v1"):
        make_vector_env(EnvSpec("Pendulum-v1", parse_perturbation("mass=2"), num_envs=2))


def _compiled_with(env_id: str, mass: float, friction: float, gravity: Any) -> Any:
    """The env's model compiled by MuJoCo from its XML with the edited values written into the
    spec: every body's inertial made explicit (mass and principal inertia times ``mass``, the
    nominal frame), every geom's friction times ``friction``, ``gravity`` as the option."""
    import mujoco

    env = gym.make(env_id, disable_env_checker=True)
    nominal = env.unwrapped.model  # type: ignore[attr-defined]
    spec = mujoco.MjSpec.from_file(env.unwrapped.fullpath)  # type: ignore[attr-defined]
    env.close()
    # The tasks' XML says inertiafromgeom="true", which would overwrite explicit inertials.
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    for body in spec.bodies[1:]:  # bodies[0] is the world
        i = mujoco.mj_name2id(nominal, mujoco.mjtObj.mjOBJ_BODY, body.name)
        body.explicitinertial = True
        body.mass = nominal.body_mass[i] * mass
        body.inertia = nominal.body_inertia[i] * mass
        body.ipos, body.iquat = nominal.body_ipos[i], nominal.body_iquat[i]
    for geom in spec.geoms:
        geom.friction = np.asarray(geom.friction) * friction
    spec.option.gravity = gravity
    return spec.compile()


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Humanoid-v5"])
@pytest.mark.parametrize(
    ("text", "mass", "friction", "gravity"),
    [
        ("mass=1.5", 1.5, 1.0, (0, 0, -9.81)),
        ("mass=2", 2.0, 1.0, (0, 0, -9.81)),
        ("gravity=moon,mass=0.5,friction=0.8", 0.5, 0.8, (0, 0, -1.62)),
    ],
)
def test_an_edited_model_equals_one_compiled_with_the_edited_values(
    env_id: str, text: str, mass: float, friction: float, gravity: Any
) -> None:
    """Derived constants (subtree masses, the invweight0 contact constants, mean mass and
    inertia),
    the subtree CoM at qpos0 and 100 control steps of a fixed action sequence, falling into
    contact, agree with MuJoCo's own compilation of the edited model within 1e-8."""
    import mujoco

    env = make_env(env_id, parse_perturbation(text))
    ours = env.unwrapped.model  # type: ignore[attr-defined]
    frame_skip = env.unwrapped.frame_skip  # type: ignore[attr-defined]
    env.close()
    ref = _compiled_with(env_id, mass, friction, gravity)
    for field in ("body_mass", "body_inertia", "body_subtreemass", "body_invweight0"):
        np.testing.assert_allclose(getattr(ours, field), getattr(ref, field), rtol=1e-8, atol=0)
    for field in ("dof_invweight0", "geom_friction"):
        np.testing.assert_allclose(getattr(ours, field), getattr(ref, field), rtol=1e-8, atol=0)
    np.testing.assert_allclose(ours.opt.gravity, ref.opt.gravity, rtol=0, atol=1e-12)
    for stat in ("meanmass", "meaninertia"):  # the solver's tolerance scales with meaninertia
        np.testing.assert_allclose(getattr(ours.stat, stat), getattr(ref.stat, stat), rtol=1e-8)
    d_ours, d_ref = mujoco.MjData(ours), mujoco.MjData(ref)
    mujoco.mj_forward(ours, d_ours)
    mujoco.mj_forward(ref, d_ref)
    np.testing.assert_allclose(d_ours.subtree_com, d_ref.subtree_com, rtol=0, atol=1e-8)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(100, ours.nu))
    contacts = 0
    for a in actions:
        d_ours.ctrl[:] = d_ref.ctrl[:] = a
        mujoco.mj_step(ours, d_ours, frame_skip)
        mujoco.mj_step(ref, d_ref, frame_skip)
        contacts += d_ours.ncon
    assert contacts > 5  # the steps exercise contacts, where stale constants would show
    np.testing.assert_allclose(d_ours.qpos, d_ref.qpos, rtol=0, atol=1e-8)
    np.testing.assert_allclose(d_ours.qvel, d_ref.qvel, rtol=0, atol=1e-8)


def test_mass_edit_without_recomputed_constants_would_be_caught() -> None:
    """The check above is sensitive to exactly the fault it guards against: edited masses whose
    derived constants stay nominal differ from the compiled model by far more than 1e-8."""
    env = gym.make("Hopper-v5", disable_env_checker=True)
    stale = env.unwrapped.model  # type: ignore[attr-defined]
    stale.body_mass[:] *= 1.5
    stale.body_inertia[:] *= 1.5
    env.close()
    ref = _compiled_with("Hopper-v5", 1.5, 1.0, (0, 0, -9.81))
    assert np.abs(stale.body_subtreemass - ref.body_subtreemass).max() > 1.0


def test_a_broken_simulation_warns_once_in_the_log_and_fails_its_episode(tmp_path: Path) -> None:
    """Masses of 1e-300 make MuJoCo warn at every step: the warning is logged once (repeats are
    counted), no ``MUJOCO_LOG.TXT`` appears in the working directory, and the episode fails
    where it ends (one line naming the env and what MuJoCo said), not recorded as a return."""
    code = (
        "import numpy as np\n"
        "from gppo.envs import make_env, parse_perturbation, simulation\n"
        "from gppo.errors import NumericalError\n"
        "env = make_env('Walker2d-v5', parse_perturbation('mass=1e-300'))\n"
        "env.reset(seed=0)\n"
        "try:\n"
        "    for _ in range(1000):\n"
        "        env.step(np.ones(6))\n"
        "except NumericalError as err:\n"
        "    print(err)\n"
        "print(sum(simulation._WARNED.values()))\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    said, count = done.stdout.strip().splitlines()
    assert said.startswith("Walker2d-v5/mass=1e-300: MuJoCo could not simulate an episode: ")
    assert "a singular inertia matrix" in said
    assert int(count) >= 2  # warned more than once ...
    assert done.stderr.count("MuJoCo: ") == 1  # ... and shown once


def test_an_episode_whose_simulation_broke_midway_fails_where_it_ends() -> None:
    """A simulation that breaks after the reset (velocities made NaN mid-episode, which MuJoCo
    answers by resetting the state and going on): the episode's end raises, naming the env; a
    clean episode of the same env passes through."""
    env = make_env("Walker2d-v5", parse_perturbation("gravity=0.5"))
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.zeros(6))
    env.unwrapped.data.qvel[:] = np.nan  # type: ignore[attr-defined]

    def until_the_episode_ends() -> None:
        for _ in range(1000):
            if any(env.step(np.zeros(6))[2:4]):
                return

    with pytest.raises(NumericalError, match=r"^Walker2d-v5/gravity=0.5: MuJoCo could not simul"):
        until_the_episode_ends()
    env.reset(seed=1)
    ended = False
    for _ in range(1000):
        _, _, terminated, truncated, _ = env.step(np.zeros(6))
        if terminated or truncated:
            ended = True
            break
    assert ended
    env.close()
