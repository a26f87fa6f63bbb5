"""The simulated scenes: gymnasium API, determinism, experts, recording, closed loop, plugins."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="pybullet is not installed (pip install 'mixip[sim]')")
pytest.importorskip("gymnasium", reason="gymnasium is not installed (pip install 'mixip[sim]')")

import gymnasium  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import mixip  # noqa: E402
import mixip.logs  # noqa: E402
import mixip.simulators as sim  # noqa: E402
from mixip.registry import build_registries, get_plugin_manager  # noqa: E402
from mixip.runtime import Loop  # noqa: E402
from mixip.simulators.recording import EVALUATE, RECORD, expert_episode  # noqa: E402
from mixip.testing import check_robot, check_sensor  # noqa: E402

SCENES = ["handover", "handover-tools", "high-five", "mobile-meet", "brigade"]
HANDOVERS = ["handover", "handover-tools"]
N_RECORDED = 16
NARROW = {"radius": 0.08}     # handover points close enough for a model of 16 demonstrations


@pytest.fixture(scope="module")
def recording():
    return sim.record("handover", n=N_RECORDED, seed=0, **NARROW)


@pytest.fixture(scope="module")
def model(recording):
    return mixip.InteractionPrimitives(observed="giver", n_basis=20).fit(recording)


def _episode(scene, seed, steps):
    """Observations of ``steps`` expert steps after a reset with ``seed``."""
    obs = [scene.reset(seed=seed)[0]]
    for _ in range(steps):
        obs.append(scene.step(scene.expert_action())[0])
    return np.array(obs)


@pytest.mark.parametrize("name", SCENES)
def test_check_env(name):
    scene = sim.make(name, render_mode="rgb_array")
    try:
        with pytest.warns(UserWarning, match="symmetric and normalized"):
            check_env(scene.unwrapped)
        frame = scene.render()
        assert frame.shape == (*scene.render_size[::-1], 3) and frame.dtype == np.uint8
    finally:
        scene.close()
        scene.close()


def test_scenes_coexist_and_are_deterministic():
    first, second = sim.make("handover"), sim.make("handover")
    try:
        assert first.client != second.client
        a, b = _episode(first, 3, 60), _episode(second, 3, 60)
        assert np.array_equal(a, b)                    # bit for bit, on separate clients
        assert np.array_equal(_episode(first, 3, 60), a)          # and after another reset
        assert not np.array_equal(_episode(first, 4, 60), a)
    finally:
        first.close()
        second.close()


def test_recorded_demonstration_is_reproducible():
    scene = sim.make("handover")
    try:
        one = expert_episode(scene, 11)
        assert np.array_equal(expert_episode(scene, 11), one)
        assert not np.array_equal(expert_episode(scene, 12)[:50], one[:50])
    finally:
        scene.close()


@pytest.mark.parametrize("space", ["task", "joint"])
@pytest.mark.parametrize("name", HANDOVERS)
def test_expert_succeeds_and_holding_still_fails(name, space):
    scene = sim.make(name, space=space)
    try:
        scene.reset(seed=5)
        while not scene.finished:
            scene.step(scene.expert_action())
        assert scene.outcome.success, scene.outcome.reason
        assert 0 <= scene.info()["handover_distance"] <= scene.grasp_tolerance
        obs, _ = scene.reset(seed=5)
        still = scene.dof_state("taker")[0]
        if space == "joint":
            assert np.array_equal(still, obs[6:12])
        terminated = truncated = False
        while not (terminated or truncated):
            _, reward, terminated, truncated, info = scene.step(still)
            assert reward == 0.0
        assert not scene.outcome.success and info["dropped"]
        assert scene.fault("taker") == "the tool was dropped"
    finally:
        scene.close()


def test_handover_arms_are_tcp_poses_or_joints():
    with pytest.raises(ValueError, match=r"space must be 'task' \(the TCP's position and yaw, "
                       r"x y z yaw \(m, rad\)\) or 'joint' \(the six joint angles \(rad\)\), "
                       r"got 'cartesian'"):
        sim.make("handover", space="cartesian")
    task, joint = sim.make("handover", sensor_noise=0.0), sim.make(
        "handover", space="joint", sensor_noise=0.0)
    try:
        assert [(a.name, a.dofs) for a in task.agents] == [("giver", 4), ("taker", 4)]
        assert [(a.name, a.dofs) for a in joint.agents] == [("giver", 6), ("taker", 6)]
        assert task.action_space.shape == (4,) and joint.action_space.shape == (6,)
        for scene in (task, joint):
            scene.reset(seed=3)
            for _ in range(150):
                scene.step(scene.expert_action())
        # the giver runs the same script in both: its task-space samples are the position
        # and yaw of the TCP at its joint samples
        _, tcp = task.samples()
        _, q = joint.samples()
        giver = task.layout["giver"]
        for row, joints in zip(tcp, q, strict=True):
            frame = giver.tcp(joints[:6])
            assert np.allclose(row[:3], frame[:3, 3], atol=1e-12)
            turn = row[3] - math.atan2(frame[1, 0], frame[0, 0])
            assert math.remainder(turn, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
        # the taker's robot reports its TCP's values, and the expert's task-space command
        # puts the TCP where the joint expert's would be
        state = task.robots()["taker"].state()
        assert state.q.shape == (4,) and state.qd.shape == (4,)
        assert np.allclose(state.q[:3], task.tcp("taker"), atol=1e-6)
        assert np.allclose(state.q[:3], joint.tcp("taker"), atol=1e-3)
    finally:
        task.close()
        joint.close()


def test_quaternion_rotation_is_pybullets_bit_for_bit():
    import pybullet

    from mixip.simulators.scene import quaternion_rotation, transform_point

    rng = np.random.default_rng(0)
    for _ in range(200):
        quaternion = (rng.normal(size=4) * rng.uniform(0.5, 2.0)).tolist()
        ours = np.array(quaternion_rotation(quaternion))
        assert np.array_equal(ours, np.reshape(pybullet.getMatrixFromQuaternion(quaternion),
                                               (3, 3)))
        position, point = rng.normal(size=3), rng.normal(size=3)
        assert np.allclose(transform_point(position, quaternion, point),
                           ours @ point + position, atol=1e-15)


def test_handover_tools_has_three_tasks():
    scene = sim.make("handover-tools")
    try:
        tasks = set()
        for seed in range(12):
            tasks.add(scene.reset(seed=seed)[1]["task"])
        assert tasks == {0, 1, 2}
    finally:
        scene.close()


def test_episode_seeds_are_disjoint():
    record, evaluate = sim.episode_seeds(0, 100, RECORD), sim.episode_seeds(0, 100, EVALUATE)
    assert len(set(record) | set(evaluate)) == 200
    assert sim.episode_seeds(0, 5) == record[:5]


def test_recording_writes_and_loads(recording, tmp_path):
    assert len(recording) == N_RECORDED
    assert [a.name for a in recording.agents] == ["giver", "taker"]
    assert recording.labels is None and set(recording.tasks) == {0}
    meta = json.loads(sim.write_recording(recording, tmp_path).read_text())
    assert meta["agents"] == [{"name": "giver", "dofs": 4}, {"name": "taker", "dofs": 4}]
    assert (meta["rate_hz"], meta["scene"], meta["seed"]) == (50.0, "handover", 0)
    agents = [mixip.Agent("giver", 4), mixip.Agent("taker", 4)]
    loaded = mixip.load_demonstrations(tmp_path, agents)
    for a, b in zip(loaded, recording, strict=True):
        assert np.array_equal(a, b)
    again = sim.load_recording(tmp_path)
    assert again.agents == recording.agents and len(again) == N_RECORDED


def test_record_reports_progress():
    calls = []
    demos = sim.record("handover", n=1, seed=1, progress=lambda done, n: calls.append((done, n)))
    assert calls == [(1, 1)] and demos[0].shape[1] == 8


def test_a_failed_expert_episode_is_replaced_by_the_next_of_the_stream(monkeypatch, tmp_path,
                                                                      capsys):
    """The expert's failures are left out, the stream's next seeds recorded, and listed."""
    from mixip.simulators import recording as rec

    stream = sim.episode_seeds(3, 6, RECORD)
    bad = {stream[1], stream[3]}

    def expert(scene, seed):                   # the real expert, failing on two seeds
        scene.reset(seed=seed)
        if seed in bad:
            raise rec.ExpertFailed(seed, "the tool is not on its place")
        return np.full((5, 8), float(seed % 97))

    monkeypatch.setattr(rec, "expert_episode", expert)
    calls = []
    demos = sim.record("handover", n=4, seed=3, progress=lambda d, n: calls.append((d, n)))
    assert demos.seeds == (stream[0], stream[2], stream[4], stream[5])
    assert [d[0, 0] for d in demos] == [float(s % 97) for s in demos.seeds]
    assert demos.failed == ((stream[1], "the tool is not on its place"),
                            (stream[3], "the tool is not on its place"))
    assert calls[-1] == (4, 4) and all(d <= n for d, n in calls)
    meta = json.loads(sim.write_recording(demos, tmp_path / "out").read_text())
    assert meta["failed_episodes"] == [{"seed": str(stream[1]), "reason": demos.failed[0][1]},
                                       {"seed": str(stream[3]), "reason": demos.failed[1][1]}]
    with pytest.raises(RuntimeError, match=rf"failed 2 of 4 episodes, more than "
                                           rf"max_failures=1 \(the first, seed {stream[1]}"):
        sim.record("handover", n=4, seed=3, max_failures=1)
    with pytest.raises(ValueError, match="max_failures"):
        sim.record("handover", n=4, seed=3, max_failures=-1)
    from mixip.cli import main

    assert main(["sim", "record", "handover", "-n", "4", "--seed", "3", "-o",
                 str(tmp_path / "cli")]) == 0
    assert f"the expert failed 2 episode(s) (seed {stream[1]}: the tool" in capsys.readouterr().out


def test_closed_loop_known_phase(model):
    result = sim.evaluate("handover", model, episodes=4, seed=0, known_phase=True, **NARROW)
    print(f"\nclosed loop, {N_RECORDED} demos, known phase: success "
          f"{result['success_rate']:.0%}, realtime x{result['realtime_factor']:.1f}, "
          f"{result['control_rate_hz']:.0f} ticks/s, handover distance "
          f"{result['mean_handover_distance'] * 100:.1f} cm")
    assert result["success_rate"] >= 0.5
    assert len(result["episodes"]) == 4 and result["realtime_factor"] > 1.0
    row = result["episodes"][0]
    assert {"success", "time_to_completion", "handover_distance", "dropped", "halts",
            "halt_reasons"} <= set(row)


def test_evaluate_checks_the_model(model):
    with pytest.raises(ValueError, match="known_phase=True"):
        sim.evaluate("handover", model, episodes=1)


def test_loop_drives_the_scene(model):
    scene = sim.make("handover")
    try:
        scene.reset(seed=2)
        loop = Loop(scene.sensor(), model.session(), scene.robots(), rate_hz=50,
                    clock=scene.clock, sleep=scene.sleep)
        stats = loop.run(ticks=25)
        assert stats.ticks == 25 and stats.readings >= 24 and stats.commands >= 24
        assert scene.clock() == pytest.approx(24 / 50)
    finally:
        scene.close()


def test_robots_and_sensor_pass_the_checks():
    scene = sim.make("handover")
    try:
        scene.reset(seed=0)
        robots = scene.robots()
        assert list(robots) == ["taker"]
        check_robot(robots["taker"])
        sensor = scene.sensor()
        reading = sensor.read(0.0)                  # the sample taken at the reset
        assert reading.t == 0.0 and reading.data["phase"] == 0.0
        assert sensor.read(0.0) is None             # no time has passed
        check_sensor(sensor, timeout=0.05)          # waiting lets simulated time pass
        assert scene.clock() > 0.0
        assert "phase" not in scene.sensor(known_phase=False).read(None).data
    finally:
        scene.close()


def test_names_make_and_gymnasium_ids():
    assert set(SCENES) <= set(sim.names())
    with pytest.raises(mixip.UnknownPluginError, match="handover"):
        sim.make("handovr")
    from mixip.simulators import registration

    assert set(registration.GYMNASIUM_IDS) == set(SCENES)
    env = gymnasium.make("mixip/Handover-v0")
    try:
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
    finally:
        env.close()


def test_a_third_party_scene_is_listed_and_made():
    class Plugin:
        @mixip.hookimpl
        def mixip_register_scenes(self, registry):
            registry.add("tiny-handover", lambda **params: sim.make("handover", **params),
                         description="a third party's scene")

    registries = build_registries(get_plugin_manager(plugins=[Plugin()]))
    assert {"handover", "tiny-handover"} <= set(registries.scene.names())
    scene = registries.scene.create("tiny-handover", radius=0.1)
    try:
        assert scene.radius == 0.1
    finally:
        scene.close()


def test_importing_the_package_stays_light():
    code = textwrap.dedent("""
        import sys, mixip.simulators, mixip
        mixip.default_registries()
        print(",".join(m for m in ("pybullet", "gymnasium") if m in sys.modules))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == ""


def test_mixip_sim_records_fits_and_evaluates(tmp_path, capsys, recording, model):
    from mixip.cli import main

    folder = tmp_path / "demos"
    sim.write_recording(recording, folder)
    lines = []
    # mixip fit reads the agents and the observed one from recording.json
    assert main(["fit", str(folder), "-o", str(tmp_path / "m.npz"), "--n-basis", "20"],
                out=lines.append) == 0
    assert "giver (4) + taker (4)" in lines[0]
    lines.clear()
    assert main(["sim", "eval", "handover", str(tmp_path / "m.npz"), "-n", "1", "--seed",
                 "0", "--known-phase", "--json"], out=lines.append) == 0
    result = json.loads("\n".join(lines))
    assert set(result) >= {"success_rate", "realtime_factor", "control_rate_hz", "episodes"}
    assert len(result["episodes"]) == 1
    lines.clear()
    assert main(["sim", "record", "handover", "-n", "1", "-o", str(tmp_path / "one"),
                 "--seed", "3"], out=lines.append) == 0
    assert lines[0].startswith("wrote 1 demonstrations of handover")
    assert "recording handover [" in capsys.readouterr().err
    assert len(list((tmp_path / "one").glob("demo*.txt"))) == 1
    capsys.readouterr()
    assert main(["fit", str(tmp_path / "one" / "nope"), "-o", str(tmp_path / "x.npz")]) == 2
    assert "give --agents and --observed" in capsys.readouterr().err
    for command in (["eval", "handover", str(tmp_path / "m.npz")],
                    ["record", "handover", "-o", str(tmp_path / "two")]):
        with pytest.raises(SystemExit):
            main(["sim", *command, "--jobs", "0"])
        assert "argument --jobs: expected a non-zero integer" in capsys.readouterr().err


def test_mixip_sim_takes_scene_parameters(tmp_path, capsys):
    from mixip.cli import main

    folder = tmp_path / "joints"
    assert main(["sim", "record", "handover", "-n", "6", "-o", str(folder), "--seed", "1",
                 "--param", "space=joint", "--param", "radius=0.1"], out=lambda _m: None) == 0
    meta = json.loads((folder / "recording.json").read_text())
    assert meta["agents"] == [{"name": "giver", "dofs": 6}, {"name": "taker", "dofs": 6}]
    assert meta["params"] == {"space": "joint", "radius": 0.1}
    assert main(["fit", str(folder), "-o", str(tmp_path / "m.npz"), "--n-basis", "8"],
                out=lambda _m: None) == 0
    capsys.readouterr()
    # the default scene is in task space: the joint model is refused, saying what to pass
    evaluate = ["sim", "eval", "handover", str(tmp_path / "m.npz"), "-n", "1", "--known-phase"]
    assert main([*evaluate, "--json"], out=lambda _m: None) == 2
    assert ("the scene's arms are in 'task' space: make it with the parameters its "
            "demonstrations were recorded with") in capsys.readouterr().err
    lines = []
    assert main([*evaluate, "--json", "--param", "space=joint", "--param", "radius=0.1"],
                out=lines.append) == 0
    assert len(json.loads("\n".join(lines))["episodes"]) == 1
    with pytest.raises(SystemExit):
        main([*evaluate, "--param", "space"])
    assert "expected KEY=VALUE with KEY a parameter name, got 'space'" in (
        capsys.readouterr().err)
    assert main([*evaluate, "--param", "space=cartesian"]) == 2
    assert "space must be 'task'" in capsys.readouterr().err


def test_mixip_run_drives_a_scene_by_configuration(tmp_path, model, capsys):
    from mixip.cli import main

    model.save(tmp_path / "model.npz")
    (tmp_path / "run.toml").write_text(
        'model = "model.npz"\nrate_hz = 50\n\n'
        '[scene]\nkind = "handover"\nseed = 5\nknown_phase = true\nradius = 0.08\n\n'
        '[log]\nkind = "mcap"\npath = "run.mcap"\n')
    assert main(["run", str(tmp_path / "run.toml"), "--json", "--quiet"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["readings"] > 100 and stats["commands"] > 100
    assert stats["stopped_by"] in ("sensor end", "halt")
    topics = mixip.logs.log_topics(tmp_path / "run.mcap")
    assert {"/mixip/command", "/mixip/phase"} <= set(topics)
    (tmp_path / "bad.toml").write_text(
        'model = "model.npz"\n[scene]\nkind = "handover"\n[sensor]\nkind = "skeleton"\n')
    assert main(["run", str(tmp_path / "bad.toml")]) == 2
    assert "a [scene] gives the sensor and the robots itself" in capsys.readouterr().err


def test_a_recording_spans_the_expert_movement_the_true_phase_normalises():
    scene = sim.make("handover")
    try:
        samples = expert_episode(scene, 11)
        # success is decided before the expert's movement ends; the recording goes on to
        # its end, so sample i is at phase i / (n - 1) = true_phase(i / 50 Hz)
        assert scene.outcome.success and scene.outcome.completed_at < scene.duration
        assert len(samples) == int(np.floor(scene.duration * 50 + 1e-9)) + 1
        last = (len(samples) - 1) / 50.0
        assert scene.true_phase(last) == pytest.approx(1.0, abs=1 / 50 / scene.duration)
    finally:
        scene.close()


def test_frames_are_captured_every_period_and_written(model, tmp_path):
    from mixip.simulators.video import write_gif, write_strip

    result = sim.evaluate("handover", model, episodes=1, seed=0, known_phase=True,
                          frame_every=0.5, **NARROW)
    (frames,) = result["frames"]
    assert "frames" not in result["episodes"][0]
    times = np.array([t for t, _ in frames])
    assert times[0] == 0.0 and np.all(np.diff(times) == pytest.approx(0.5, abs=1 / 120))
    assert len(frames) == int(result["episodes"][0]["simulated_s"] / 0.5 + 1e-9) + 1
    assert frames[0][1].shape == (240, 320, 3) and frames[0][1].dtype == np.uint8
    assert not np.array_equal(frames[0][1], frames[-1][1])          # the arms moved
    gif = write_gif(frames, tmp_path / "e.gif")
    from PIL import Image

    with Image.open(gif) as image:
        assert image.format == "GIF" and image.n_frames == len(frames)
        assert image.info["duration"] == 500
    with pytest.raises(FileExistsError, match="exists; choose another name"):
        write_gif(frames, gif)
    strip = write_strip(frames, tmp_path / "s.png", count=4, title="handover")
    assert strip.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ValueError, match="no frames to write"):
        write_strip([], tmp_path / "t.png")
    scene = sim.make("handover")
    try:
        with pytest.raises(ValueError, match="needs render_mode='rgb_array'"):
            scene.capture(0.1)
    finally:
        scene.close()


def test_sim_eval_writes_a_video_of_every_episode(tmp_path, model, capsys):
    from mixip.cli import main

    model.save(tmp_path / "m.npz")
    args = ["sim", "eval", "handover", str(tmp_path / "m.npz"), "-n", "1", "--known-phase",
            "--video", str(tmp_path / "videos")]
    lines = []
    assert main(args, out=lines.append) == 0
    assert (tmp_path / "videos" / "episode-000.gif").read_bytes()[:6] == b"GIF89a"
    assert lines[-1] == f"wrote 1 videos into {tmp_path / 'videos'}"
    capsys.readouterr()
    assert main(args) == 2                                    # never replaced
    assert "--video would replace" in capsys.readouterr().err


@pytest.mark.parametrize("hold_s", [0.0, 1.5])
def test_the_giver_waits_for_the_grasp_then_lets_go(hold_s):
    scene = sim.make("handover", hold_s=hold_s)
    try:
        scene.reset(seed=8)
        home = scene.dof_state("taker")[0]
        release = scene.episode["release_at"]
        phases = []
        while not scene.finished:                        # the taker never comes
            scene.step(home)
            phases.append((scene.clock(), scene.true_phase(scene.clock())))
        info = scene.info()
        assert info["dropped"] and info["giver_waited"] == pytest.approx(hold_s, abs=1e-9)
        # the giver's clock, hence its true phase, stands still while it waits
        waiting = [p for t, p in phases if release + 0.05 < t < release + hold_s - 0.05]
        if hold_s:       # to within a physics step (the wait is counted in steps)
            assert np.ptp(waiting) <= 2 * scene.time_step / scene.duration
            assert waiting[0] == pytest.approx(release / scene.duration, abs=0.01)
    finally:
        scene.close()
    with pytest.raises(ValueError, match="hold_s must be a number of seconds >= 0, got -1"):
        sim.make("handover", hold_s=-1)


def test_mixip_demo_scene_records_fits_evaluates_and_films(tmp_path, monkeypatch):
    import mixip.simulators.demo as demo
    from mixip.cli import main

    monkeypatch.setattr(demo, "DEMOS", 6)
    monkeypatch.setattr(demo, "EPISODES", 1)
    monkeypatch.setattr(demo, "N_BASIS", 10)
    lines = []
    assert main(["demo", "--scene", "handover", "--out", str(tmp_path)], out=lines.append) == 0
    assert lines[0].startswith("[1/4] recording 6 expert demonstrations of 'handover'")
    assert any(line.strip().startswith("success ") for line in lines)
    assert (tmp_path / "mixip-demo-handover.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(mixip.UnknownPluginError, match="handvoer"):
        demo.run_scene_demo("handvoer", tmp_path, say=lambda _m: None)


def test_high_five_expert_meets_the_palm_and_a_still_robot_misses_it():
    scene = sim.make("high-five")
    try:
        assert scene.sample_rate_hz == 30.0 and [a.name for a in scene.agents] == ["person",
                                                                                  "robot"]
        samples = expert_episode(scene, 5)
        assert scene.outcome.success and scene.outcome.reason == "high five"
        episode = scene.episode
        assert episode["up_at"] - scene.window <= scene.info()["contact_at"]
        assert len(samples) == int(np.floor(scene.duration * 30 + 1e-9)) + 1
        # the person's columns are its wrist and elbow, an upper arm and forearm apart
        from mixip.simulators.high_five import FOREARM, SHOULDER, UPPER_ARM

        wrist, elbow = samples[:, :3], samples[:, 3:6]
        np.testing.assert_allclose(np.linalg.norm(elbow - SHOULDER, axis=1), UPPER_ARM,
                                   atol=0.01)
        np.testing.assert_allclose(np.linalg.norm(wrist - elbow, axis=1), FOREARM, atol=0.01)
        obs, _ = scene.reset(seed=5)
        still = obs[6:12].copy()
        terminated = truncated = False
        while not (terminated or truncated):
            _, reward, terminated, truncated, info = scene.step(still)
        assert not scene.outcome.success and info["reason"] == "the hands did not meet"
    finally:
        scene.close()


def test_high_five_in_closed_loop(tmp_path):
    demos = sim.record("high-five", n=12, seed=0)
    model = mixip.InteractionPrimitives(observed="person", n_basis=10).fit(demos)
    result = sim.evaluate("high-five", model, episodes=3, seed=0, known_phase=True)
    assert result["success_rate"] >= 2 / 3, [r["reason"] for r in result["episodes"]]
    assert result["realtime_factor"] > 1.0


@pytest.mark.parametrize("name", ["mobile-meet", "brigade"])
def test_relay_expert_passes_the_tool_and_still_takers_fail(name):
    scene = sim.make(name)
    try:
        samples = expert_episode(scene, 4)
        info = scene.info()
        assert scene.outcome.reason == "the tool is on the destination"
        assert info["passes"] == scene.n_agents - 1 and info["giver_waited"] == 0.0
        assert samples.shape[1] == 9 * scene.n_agents
        # the bases drove: agent 0's base left its home
        assert np.ptp(samples[:, 0]) > 0.2 or np.ptp(samples[:, 1]) > 0.2
        obs, _ = scene.reset(seed=4)
        still = np.concatenate([obs[9 * i:9 * (i + 1)] for i in range(1, scene.n_agents)])
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = scene.step(still)
        assert not scene.outcome.success and info["passes"] == 0
    finally:
        scene.close()


def test_relay_base_boxes_are_where_the_arms_stand_when_a_frame_is_rendered():
    """The boxes (seen, never touched) are moved only for a frame, to the arms' bases."""
    scene = sim.make("mobile-meet", render_mode="rgb_array")
    try:
        assert scene.render().shape[2] == 3                  # before any episode too
        scene.reset(seed=1)
        assert not scene._stale_bases                        # placed where they start
        for _ in range(60):
            scene.step(scene.expert_action())
        p = scene._p
        moved = [name for name, base in scene._bases.items()
                 if abs(base[0] - scene.homes[int(name[-1])][0]) > 0.05]
        assert moved and scene._stale_bases                  # moved since the last frame
        scene.render()
        assert not scene._stale_bases
        for name, base in scene._bases.items():
            box, turn = p.getBasePositionAndOrientation(scene._base_bodies[name],
                                                        physicsClientId=scene.client)
            arm, arm_turn = p.getBasePositionAndOrientation(scene.arms[name].body,
                                                            physicsClientId=scene.client)
            np.testing.assert_allclose(box[:2], base[:2], atol=1e-9)
            np.testing.assert_allclose(box[:2], arm[:2], atol=1e-9)
            np.testing.assert_allclose(turn, arm_turn, atol=1e-7)
    finally:
        scene.close()


def test_brigade_has_three_to_five_agents_and_checks_them():
    scene = sim.make("brigade", agents=5)
    try:
        assert [a.name for a in scene.agents] == [f"agent{i}" for i in range(5)]
        assert scene.action_space.shape == (36,)
    finally:
        scene.close()
    with pytest.raises(ValueError, match="agents must be an integer >= 2, got 1"):
        sim.make("brigade", agents=1)
    with pytest.raises(ValueError, match="mobile-meet has 2 agents, got agents=3"):
        sim.make("mobile-meet", agents=3)


def test_brigade_in_closed_loop():
    # 40 demonstrations and 20 bases: with 12 of each the two takers' 11 s movements are
    # too coarse to be grasped from (1 of 6 episodes here)
    demos = sim.record("brigade", n=40, seed=0, n_jobs=2)
    model = mixip.InteractionPrimitives(observed="agent0", n_basis=20).fit(demos)
    result = sim.evaluate("brigade", model, episodes=3, seed=0, known_phase=True, n_jobs=2)
    assert result["success_rate"] >= 2 / 3, [r["reason"] for r in result["episodes"]]


def test_matrix_quaternion_equals_scipy_up_to_sign():
    from scipy.spatial.transform import Rotation

    from mixip.simulators.scene import _matrix_quaternion

    rotations = [*Rotation.random(500, random_state=3).as_matrix(), np.eye(3),
                 np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                 np.diag([-1.0, -1.0, 1.0])]
    for rotation in rotations:
        ours = np.array(_matrix_quaternion(rotation))
        theirs = Rotation.from_matrix(rotation).as_quat()
        assert min(np.abs(ours - theirs).max(), np.abs(ours + theirs).max()) < 1e-12
