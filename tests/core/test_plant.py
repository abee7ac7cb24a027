"""The torque-level plant (`core/plant.py`): same model = direct integration, mismatch, noise,
saturation."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import _plant_config, _runs, one_error_line
from typer.testing import CliRunner

from torqueopt_cli.cli import app
from torqueopt_cli.core.config import PlantConfig
from torqueopt_cli.core.loading import parse_config
from torqueopt_cli.core.plant import build_plant, plant_model, rotor_of
from torqueopt_cli.core.robots import load_robot
from torqueopt_cli.exceptions import ConfigError

#: The paper's 30 cm line on the PUMA 560, cut short (1 ms steps).


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_same_model_plant_equals_direct_integration(integrator):
    """ABA(θ, θ̇, Hθ̈ + b) = θ̈: with the controller's own model the plant changes nothing but
    rounding, on the compiled and hybrid paths' results too."""
    sim = {"dt": 1e-3, "duration": 0.4, "integrator": integrator}
    direct = _runs(_plant_config(simulation=sim))
    planted = _runs(_plant_config(plant={"enabled": True}, simulation=sim))
    for label, ref in direct.items():
        rec, ref_rec = planted[label].record, ref.record
        assert rec.status == ref_rec.status == "ok"
        # with Euler a method with a kernel keeps the compiled loop (`CompiledPlantStepper`)
        kernel = label == "pseudoinverse" and integrator == "euler"
        assert rec.loop == ("compiled" if kernel else "python")
        assert ref_rec.loop != "python" or integrator == "rk4"
        np.testing.assert_allclose(rec.q, ref_rec.q, rtol=0, atol=1e-11)
        np.testing.assert_allclose(rec.qd, ref_rec.qd, rtol=0, atol=1e-9)
        np.testing.assert_allclose(rec.qdd, ref_rec.qdd, rtol=0, atol=1e-7)
        np.testing.assert_allclose(rec.tau, ref_rec.tau, rtol=0, atol=1e-8)
        np.testing.assert_array_equal(rec.tau_applied, rec.tau)  # no saturation
        assert ref_rec.tau_applied is None
        row, ref_row = planted[label].row, ref.row
        assert row["saturation_time_s"] == 0.0 and np.isnan(ref_row["saturation_time_s"])
        assert row["max_position_error_m"] == pytest.approx(ref_row["max_position_error_m"],
                                                            rel=1e-6, abs=1e-12)  # fmt: skip


def test_no_plant_keeps_the_resolved_config():
    """Without a plant the resolved config (config.toml, digests, sweep case ids) has no
    plant table; with one it has."""
    off = parse_config(_plant_config(), "cfg.toml").resolved()
    assert "plant" not in off and all("plant" not in s for s in off["scenarios"])
    on = parse_config(_plant_config(plant={"enabled": True, "payload_mass": 1.0}), "c").resolved()
    assert on["plant"]["payload_mass"] == 1.0 and on["scenarios"][0]["plant"]["enabled"]


def test_payload_mismatch_grows_the_error_without_feedback_and_feedback_bounds_it():
    """A heavier payload the controller does not know pulls the tip further off the path
    (open loop: the error grows with the mass); the Cartesian feedback keeps it far smaller."""
    errors = {}
    for fb in (None, {"kp": 400.0, "kd": 40.0}):
        for mass in (0.0, 1.0, 2.0, 5.0):
            runs = _runs(_plant_config(plant={"enabled": True, "payload_mass": mass}, feedback=fb,
                                 methods=["pseudoinverse"]))  # fmt: skip
            row = runs["pseudoinverse"].row
            assert row["status"] == "ok"
            errors[fb is not None, mass] = row["max_position_error_m"]
    open_loop = [errors[False, m] for m in (0.0, 1.0, 2.0, 5.0)]
    closed = [errors[True, m] for m in (0.0, 1.0, 2.0, 5.0)]
    assert open_loop == sorted(open_loop) and open_loop[0] < 1e-5 < open_loop[1]
    assert closed == sorted(closed)
    for m in (1.0, 2.0, 5.0):
        assert errors[True, m] < 0.2 * errors[False, m]
    # Bounded: the closed-loop error levels off as the transient settles (kp = 400 1/s²,
    # kd = 40 1/s: critically damped, 0.1 s), the open-loop one keeps growing.
    assert closed[-1] < 0.05


def test_payload_adds_its_mass_and_gravity_torque(puma):
    cfg = PlantConfig(enabled=True, payload_mass=2.0, payload_com=(0.0, 0.0, 0.1))
    model = plant_model(puma.model, puma.tip_id, cfg, rotor_of(puma))
    base = pin.computeTotalMass(puma.model)
    assert pin.computeTotalMass(model) == pytest.approx(base + 2.0)
    q = np.array([0.1, -0.5, 0.3, 0.2, 0.4, 0.1])
    # The extra gravity torque is that of 2 kg at the payload's centre: Jᵀ(−m g).
    data = model.createData()
    g_plant = pin.computeGeneralizedGravity(model, data, q)
    g_ctrl = pin.computeGeneralizedGravity(puma.model, puma.model.createData(), q)
    frame = pin.Frame(puma.model.frames[puma.tip_id])
    placement = frame.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1]))
    probe = puma.model.copy()
    fid = probe.addFrame(pin.Frame("payload", frame.parentJoint, placement, pin.FrameType.OP_FRAME))
    pdata = probe.createData()
    pin.computeJointJacobians(probe, pdata, q)
    pin.updateFramePlacements(probe, pdata)
    J = pin.getFrameJacobian(probe, pdata, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3]
    np.testing.assert_allclose(g_plant - g_ctrl, J.T @ np.array([0, 0, 2.0 * 9.81]), atol=1e-10)


def test_mass_scale_rotor_and_friction(puma):
    q, qd, tau = np.full(6, 0.2), np.full(6, 0.5), np.arange(6.0)
    x = np.concatenate([q, qd])
    cfg = PlantConfig(
        enabled=True, mass_scale=1.5, rotor_inertia=False, friction=[1, 2, 3, 4, 5, 6]
    )
    plant = build_plant(puma, cfg, puma.effort_max)
    # Scaled links, no rotors: H = 1.5·H_links; friction −Dθ̇ adds to the applied torque.
    links = puma.model.copy()
    links.armature = np.zeros(6)
    d = links.createData()
    H = pin.crba(links, d, q)
    H = np.triu(H) + np.triu(H, 1).T
    b = pin.nonLinearEffects(links, d, q, qd)
    gravity = pin.computeGeneralizedGravity(links, d, q)
    b_plant = 1.5 * (b - gravity) + 1.5 * gravity  # every term is linear in the masses
    expected = np.linalg.solve(1.5 * H, tau - np.arange(1, 7) * qd - b_plant)
    np.testing.assert_allclose(plant.acceleration(x, tau), expected, rtol=1e-10, atol=1e-10)
    # Rotor inertia on in the plant of a controller built without it.
    bare = load_robot("puma560", rotor_inertia=False)
    with_rotor = build_plant(bare, PlantConfig(enabled=True, rotor_inertia=True), bare.effort_max)
    np.testing.assert_allclose(with_rotor.model.armature, puma.model.armature)


def test_noise_is_reproducible_from_its_seed():
    def run(seed, sigma=1e-4):
        plant = {"enabled": True, "noise_q": sigma, "noise_qd": 10 * sigma, "seed": seed}
        return _runs(_plant_config(plant=plant, feedback={"kp": 100.0, "kd": 20.0},
                             methods=["pseudoinverse"]))["pseudoinverse"].record  # fmt: skip

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)
    assert np.abs(a.q - c.q).max() > 1e-8
    quiet = run(1, sigma=0.0)
    assert np.abs(a.q - quiet.q).max() > 1e-8
    # The recorded position error is the true one: the noise-free run's error is tiny, the
    # noisy one's of the order the measured θ noise moves the tip (~1e-4 rad × ~1 m).
    err = np.linalg.norm(a.position_error, axis=1).max()
    assert 1e-6 < err < 1e-2


def test_saturation_time_on_a_case_built_to_saturate():
    """Torque limits at 80 % of the command's peak: the applied torque is clipped there,
    and the saturation time is dt × the steps where some joint was clipped."""
    free = _runs(_plant_config(plant={"enabled": True}, methods=["pseudoinverse"]))["pseudoinverse"]
    peak = np.abs(free.record.tau).max(axis=0)
    limit = (0.8 * peak).tolist()
    limit = [v if i == 1 else 1e3 for i, v in enumerate(limit)]  # joint 2 (gravity) saturates
    runs = _runs(_plant_config(plant={"enabled": True, "saturation": True},
                         torque_limits={"max": limit}, methods=["pseudoinverse"],
                         feedback={"kp": 400.0, "kd": 40.0}))  # fmt: skip
    res = runs["pseudoinverse"]
    rec, row = res.record, res.row
    assert np.all(np.abs(rec.tau_applied) <= np.array(limit) + 1e-12)
    clipped = np.any(np.abs(rec.tau) > np.array(limit), axis=1)
    assert clipped.any()
    # The applied steps only: the last row (the state at t = T) applies nothing.
    assert row["saturation_time_s"] == pytest.approx(rec.dt * clipped[:-1].sum())
    assert row["saturation_time_s"] > 0.05
    np.testing.assert_array_equal(rec.tau_applied[~clipped], rec.tau[~clipped])
    # Saturation lets the arm sag: the error is larger than the free plant's.
    assert row["max_position_error_m"] > free.row["max_position_error_m"]


@pytest.mark.parametrize(
    ("plant", "extra", "fragments"),
    [
        ({"friction": [1.0, 2.0]}, {}, ("plant.friction", "one value per joint (6), got 2")),
        ({"payload_mass": -1.0}, {}, ("plant.payload_mass", "greater than or equal to 0")),
        ({"noise_q": True}, {}, ("plant.noise_q", "valid number")),
        ({"mass_scale": 0}, {}, ("plant.mass_scale", "greater than 0")),
        ({"payloadmass": 1.0}, {}, ("plant.payloadmass", "unknown field", "payload_mass")),
        ({"rotor_inertia": True}, {"robot": {"name": "panda"}},
         ("plant.rotor_inertia", "no rotor inertia on record")),
    ],
)  # fmt: skip
def test_bad_plant_settings_are_one_line(tmp_path, plant, extra, fragments):
    import tomli_w

    data = _plant_config(plant={"enabled": True, **plant}, **extra)
    if "robot" in extra:
        data["simulation"]["q0"] = [0.0, -0.78, 0.0, -2.36, 0.0, 1.57, 0.78]
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    result = CliRunner().invoke(app, ["validate", str(path)])
    one_error_line(result, *fragments)


def test_saturation_needs_torque_limits(tmp_path):
    robot = load_robot("puma560")
    with pytest.raises(ConfigError, match="plant.saturation"):
        build_plant(robot, PlantConfig(enabled=True, saturation=True), np.full(6, np.inf))
