"""Blobs that push back (docs/math.md section 13, backend/dynamics): rigid bodies with the
renderer's contact, integrated by semi-implicit Euler."""

import numpy as np
import pytest

from skeleton_blobs.backend.checks import SceneError
from skeleton_blobs.backend.dynamics import Body, DynamicsSettings, Simulation

from conftest import make_scene

MODELS = ["single_layer_scaled", "single_layer", "dual_layer"]
STILL = dict(gravity=(0.0, 0.0, 0.0), linear_damping=0.0, angular_damping=0.0)


def _head_on(model, restitution, speed=2.0, fps=24.0):
    scene = make_scene(model, [([-1.5, 0, 0], 0.5), ([1.5, 0, 0], 0.5)]).validate()
    bodies = [Body("ACTIVE", restitution=restitution, friction=0.0, initial_velocity=(speed, 0, 0)),
              Body("ACTIVE", restitution=restitution, friction=0.0, initial_velocity=(-speed, 0, 0))]
    return Simulation(scene, bodies, DynamicsSettings(fps=fps, **STILL))


@pytest.mark.parametrize("model", MODELS)
def test_an_elastic_head_on_collision_keeps_momentum_and_energy(model):
    sim = _head_on(model, 1.0, fps=480.0)  # frames short enough to see the contact's depth
    p0, e0 = sim.momentum(), sim.kinetic_energy()
    gaps = []
    for _ in range(720):
        sim.step_frame()
        x = sim.state()[0]
        gaps.append(float(np.linalg.norm(x[1] - x[0])))
        assert np.linalg.norm(sim.momentum() - p0) <= 0.01 * 2.0 * sim.mass[0] * 2.0
    assert min(gaps) >= 0.5 * 1.0  # never through each other (half the sum of radii)
    assert min(gaps) < 0.999  # they did touch
    v = sim.state()[2]
    assert v[0, 0] < 0 < v[1, 0] and gaps[-1] > 1.0  # apart again, moving away
    assert sim.kinetic_energy() == pytest.approx(e0, rel=0.05)


def test_blobs_left_out_of_the_simulation_do_not_disturb_the_others_contacts():
    """A blob not simulated (kind NONE) ahead of a head-on pair: the pair still bounces off each
    other (the contact search numbers the simulated blobs' segments apart from the others')."""
    scene = make_scene("single_layer_scaled", [([0, 6, 0], 0.5), ([-1.5, 0, 0], 0.5), ([1.5, 0, 0], 0.5)]).validate()
    bodies = [Body("NONE"), Body("ACTIVE", restitution=1.0, friction=0.0, initial_velocity=(2.0, 0, 0)),
              Body("ACTIVE", restitution=1.0, friction=0.0, initial_velocity=(-2.0, 0, 0))]
    sim = Simulation(scene, bodies, DynamicsSettings(fps=96.0, **STILL))
    for _ in range(96):
        sim.step_frame()
    x, _, v, _ = sim.state()
    assert v[1, 0] < 0 < v[2, 0] and x[2, 0] - x[1, 0] > 1.0  # bounced: apart again, moving away
    assert np.allclose(x[0], [0, 6, 0])


@pytest.mark.parametrize("model", MODELS)
def test_restitution_sets_the_speed_after_the_bounce(model):
    sim = _head_on(model, 0.5)
    for _ in range(36):
        sim.step_frame()
    v = sim.state()[2]
    assert -v[0, 0] / 2.0 == pytest.approx(0.5, abs=0.05) and v[1, 0] / 2.0 == pytest.approx(0.5, abs=0.05)


@pytest.mark.parametrize("model", MODELS)
def test_a_blob_dropped_on_a_passive_one_comes_to_rest_on_top(model):
    scene = make_scene(model, [([0, 0, 0], 0.5), ([0, 0, 1.6], 0.4)]).validate()
    sim = Simulation(scene, [Body("PASSIVE"), Body("ACTIVE", restitution=0.3)], DynamicsSettings())
    sim.set_targets(np.tile(np.eye(4), (2, 1, 1)))
    for _ in range(120):
        sim.step_frame()
    x, _, v, _ = sim.state()
    assert np.allclose(x[0], 0.0)  # the passive one is not pushed
    assert np.linalg.norm(v[1]) < 0.05  # at rest within the 120 frames
    assert x[1, 2] - x[0, 2] == pytest.approx(0.5 + 0.4, rel=0.05)  # on top, the surfaces touching


def test_a_blob_on_the_ground_rests_at_its_radius():
    scene = make_scene("dual_layer", [([0, 0, 1.0], 0.5)]).validate()
    sim = Simulation(scene, [Body("ACTIVE", restitution=0.2)], DynamicsSettings(ground=True, ground_height=-0.25))
    for _ in range(96):
        sim.step_frame()
    x, _, v, _ = sim.state()
    assert x[0, 2] == pytest.approx(-0.25 + 0.5, rel=0.05) and np.linalg.norm(v[0]) < 0.05


def test_a_line_blob_hit_off_centre_starts_to_turn():
    scene = make_scene("dual_layer", [([[-1, 0, 0], [1, 0, 0]], 0.3), ([0.8, -1.5, 0], 0.3)]).validate()
    sim = Simulation(scene, [Body("ACTIVE", friction=0.0), Body("ACTIVE", friction=0.0, initial_velocity=(0, 3, 0))],
                     DynamicsSettings(**STILL))
    p0 = sim.momentum()
    for _ in range(24):
        sim.step_frame()
    x, q, v, w = sim.state()
    assert abs(w[0, 2]) > 0.2 and v[0, 1] > 0.1  # pushed and turning about z
    assert np.linalg.norm(sim.momentum() - p0) <= 1e-3 * np.linalg.norm(p0)


def test_a_jiggling_blob_overshoots_its_keys_and_settles():
    scene = make_scene("dual_layer", [([0, 0, 0], 0.5)]).validate()
    sim = Simulation(scene, [Body("ACTIVE", jiggle=2.0, jiggle_damping=0.2)], DynamicsSettings())
    moved = np.eye(4)
    moved[0, 3] = 1.0  # the key jumps one unit along x
    sim.set_targets(moved[None])
    xs = []
    for _ in range(72):
        sim.step_frame()
        xs.append(sim.state()[0][0, 0])
    assert max(xs) > 1.2  # overshoots
    assert xs[-1] == pytest.approx(1.0, abs=0.02)  # and settles, gravity left out


def test_several_blobs_of_one_body_move_together():
    scene = make_scene("dual_layer", [([0, 0, 0], 0.3), ([1, 0, 0], 0.3), ([3, 0, 0], 0.3)]).validate()
    bodies = [Body("ACTIVE", initial_velocity=(0, 1, 0)), Body("ACTIVE")]
    sim = Simulation(scene, bodies, DynamicsSettings(**STILL), groups=[0, 0, 1])
    for _ in range(10):
        sim.step_frame()
    poses = sim.poses()
    assert poses.shape == (2, 4, 4) and poses[0, 1, 3] == pytest.approx(10 / 24, rel=1e-3)
    assert np.allclose(poses[1], np.eye(4))


def test_bad_dynamics_settings_are_refused():
    scene = make_scene("dual_layer", [([0, 0, 0], 0.5)]).validate()
    with pytest.raises(SceneError, match="restitution"):
        Simulation(scene, [Body("ACTIVE", restitution=1.5)])
    with pytest.raises(SceneError, match="kind"):
        Simulation(scene, [Body("FLYING")])
    with pytest.raises(SceneError, match="mass"):
        Simulation(scene, [Body("ACTIVE", mass=-1.0)])
    with pytest.raises(SceneError, match="bodies"):
        Simulation(scene, [])
    with pytest.raises(SceneError, match="steps a frame"):
        Simulation(scene, [Body("ACTIVE", mass=1e-9)], DynamicsSettings(stiffness=1e9))


@pytest.mark.slow
def test_the_benchmark_steps_a_pile_of_500_blobs(capsys):
    from skeleton_blobs.backend import bench

    assert bench.main(device="cpu", dynamics=True, only=["500"]) == 0
    out = capsys.readouterr().out
    assert "dynamics 500 blobs (cpu)" in out and "frames/s" in out and "real time" in out
