"""The simulator's world models: motions, noisy late estimates with drop-outs, arm lag."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from graspkit.errors import ConfigError
from graspkit.scenario import (
    ArmLag,
    EstimateStream,
    ObjectMotion,
    PoseNoise,
    UavMotion,
    exp_so3,
    relative_pose,
)
from graspkit.transforms import invert, log_so3, make_transform, matrix_to_rpy, rpy_to_matrix

HOVER = make_transform(rpy_to_matrix([0.0, 0.0, 0.4]), [1.0, -2.0, 3.0])


def _runs(mask: np.ndarray) -> np.ndarray:
    """Lengths of the runs of True in a boolean sequence."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return edges[1::2] - edges[::2]


# --- UavMotion ------------------------------------------------------------------------------------


def test_hover_oscillation_repeats_after_one_period_without_drift() -> None:
    uav = UavMotion(
        T_world_hover=HOVER, amplitude=0.02, frequency=1.5, attitude_amplitude=0.03, seed=4
    )
    t = np.random.default_rng(0).uniform(0.0, 10.0, 50)
    np.testing.assert_allclose(uav.T_world_body(t + 1.0 / 1.5), uav.T_world_body(t), atol=1e-12)


def test_drift_shifts_each_period_by_the_drift_velocity_over_the_frequency() -> None:
    uav = UavMotion(amplitude=0.02, frequency=2.0, drift_velocity=(0.01, 0.0, -0.02), seed=1)
    t = np.linspace(0.0, 3.0, 20)
    shift = uav.T_world_body(t + 0.5)[:, :3, 3] - uav.T_world_body(t)[:, :3, 3]
    np.testing.assert_allclose(shift, np.tile([0.005, 0.0, -0.01], (20, 1)), atol=1e-12)


def test_oscillation_reaches_but_never_exceeds_its_amplitude_per_axis() -> None:
    amp = np.array([0.02, 0.03, 0.01])
    att = np.array([0.01, 0.02, 0.005])
    uav = UavMotion(
        T_world_hover=HOVER, amplitude=amp, frequency=1.0, attitude_amplitude=att, seed=7
    )
    T = uav.T_world_body(np.linspace(0.0, 1.0, 4001))
    offset = np.abs(T[:, :3, 3] - HOVER[:3, 3]).max(axis=0)
    rpy = np.abs(matrix_to_rpy(np.swapaxes(HOVER[:3, :3], 0, 1) @ T[:, :3, :3])).max(axis=0)
    np.testing.assert_allclose(offset, amp, rtol=1e-5)
    np.testing.assert_allclose(rpy, att, rtol=1e-5)


def test_body_poses_are_rigid_and_the_batch_matches_scalar_calls() -> None:
    uav = UavMotion(T_world_hover=HOVER, attitude_amplitude=0.05, seed=2)
    t = np.array([0.0, 0.13, 2.7])
    batch = uav.T_world_body(t)
    assert batch.shape == (3, 4, 4) and uav.T_world_body(0.13).shape == (4, 4)
    np.testing.assert_allclose(batch, np.stack([uav.T_world_body(x) for x in t]), atol=0)
    R = batch[:, :3, :3]
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12
    )


def test_linear_velocity_is_the_derivative_of_the_position() -> None:
    uav = UavMotion(
        amplitude=(0.02, 0.01, 0.03), frequency=1.3, drift_velocity=(0.0, 0.01, 0.0), seed=5
    )
    t = np.linspace(0.0, 2.0, 11)
    h = 1e-6
    fd = (uav.T_world_body(t + h)[:, :3, 3] - uav.T_world_body(t - h)[:, :3, 3]) / (2 * h)
    np.testing.assert_allclose(uav.linear_velocity(t), fd, atol=1e-7)


def test_phases_are_deterministic_under_a_seed_and_differ_between_seeds() -> None:
    a, b, c = UavMotion(seed=11), UavMotion(seed=11), UavMotion(seed=12)
    np.testing.assert_array_equal(a.phases, b.phases)
    assert not np.allclose(a.phases, c.phases)
    assert np.all((a.phases >= 0) & (a.phases < 2 * np.pi)) and not a.phases.flags.writeable
    d = UavMotion.from_rng(np.random.default_rng(3), amplitude=0.01)
    e = UavMotion.from_rng(np.random.default_rng(3), amplitude=0.01)
    np.testing.assert_array_equal(d.T_world_body([0.1, 0.2]), e.T_world_body([0.1, 0.2]))


def test_bad_motion_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="amplitude"):
        UavMotion(amplitude=-0.01)
    with pytest.raises(ConfigError, match="T_world_hover"):
        UavMotion(T_world_hover=np.eye(3))
    with pytest.raises(ConfigError, match="orthonormal"):
        UavMotion(T_world_hover=np.diag([2.0, 1.0, 1.0, 1.0]))
    with pytest.raises(ConfigError, match="direction"):
        ObjectMotion(direction=(0.0, 0.0, 0.0))


# --- ObjectMotion ---------------------------------------------------------------------------------


def test_a_static_object_stays_where_it_was_put() -> None:
    obj = ObjectMotion.static(HOVER)
    np.testing.assert_array_equal(
        obj.T_world_object(np.array([0.0, 5.0])), np.stack([HOVER, HOVER])
    )


def test_a_moving_object_travels_at_its_speed_along_the_normalised_direction() -> None:
    obj = ObjectMotion(T_world_start=HOVER, direction=(3.0, 4.0, 0.0), speed=0.02)
    t = np.array([0.0, 1.0, 10.0])
    p = obj.T_world_object(t)[:, :3, 3]
    np.testing.assert_allclose(p - HOVER[:3, 3], np.outer(0.02 * t, [0.6, 0.8, 0.0]), atol=1e-15)
    np.testing.assert_allclose(obj.velocity, [0.012, 0.016, 0.0])
    np.testing.assert_allclose(
        obj.T_world_object(t)[:, :3, :3], np.broadcast_to(HOVER[:3, :3], (3, 3, 3))
    )


def test_the_optional_rotation_turns_at_its_rate_about_its_axis() -> None:
    obj = ObjectMotion(T_world_start=HOVER, rotation_axis=(1.0, 0.0, 0.0), rotation_rate=0.1)
    t = np.array([0.5, 2.0, 7.0])
    R = obj.T_world_object(t)[:, :3, :3] @ HOVER[:3, :3].T
    np.testing.assert_allclose(log_so3(R), np.outer(0.1 * t, [1.0, 0.0, 0.0]), atol=1e-12)


def test_relative_pose_is_the_object_seen_from_the_body() -> None:
    uav = UavMotion(T_world_hover=HOVER, attitude_amplitude=0.05, seed=3)
    obj = ObjectMotion(T_world_start=make_transform(translation=[1.2, -2.0, 2.5]), speed=0.05)
    t = np.linspace(0.0, 1.0, 7)
    T = relative_pose(uav, obj, t)
    np.testing.assert_allclose(uav.T_world_body(t) @ T, obj.T_world_object(t), atol=1e-12)
    np.testing.assert_allclose(T, invert(uav.T_world_body(t)) @ obj.T_world_object(t), atol=1e-15)


# --- PoseNoise and EstimateStream -----------------------------------------------------------------


def test_pose_noise_has_the_configured_zero_mean_gaussian_statistics() -> None:
    n, sp, sr = 40000, 0.005, 0.02
    T = np.broadcast_to(HOVER, (n, 4, 4))
    noisy = PoseNoise(position_std=sp, rotation_std=sr).apply(T, np.random.default_rng(0))
    dp = noisy[:, :3, 3] - HOVER[:3, 3]
    dr = log_so3(noisy[:, :3, :3] @ HOVER[:3, :3].T)
    for d, s in ((dp, sp), (dr, sr)):
        assert np.all(np.abs(d.mean(axis=0)) < 4 * s / np.sqrt(n))
        np.testing.assert_allclose(d.std(axis=0), s, rtol=0.03)
        np.testing.assert_allclose(np.corrcoef(d.T), np.eye(3), atol=0.03)
    # Gaussian: about 68.3 % of samples within one σ
    assert abs(np.mean(np.abs(dp) < sp) - 0.6827) < 0.01


def test_zero_noise_returns_the_pose_unchanged() -> None:
    out = PoseNoise(position_std=0.0, rotation_std=0.0).apply(HOVER, np.random.default_rng(1))
    np.testing.assert_allclose(out, HOVER, atol=1e-15)


def _truth(t: np.ndarray) -> np.ndarray:
    return make_transform(
        rpy_to_matrix(np.outer(t, [0.0, 0.0, 0.1])), np.outer(t, [0.1, 0.0, 0.0]) + [0, 0, -0.5]
    )


def test_frames_are_captured_at_the_rate_and_arrive_after_the_latency() -> None:
    trace = EstimateStream(rate=30.0, latency=0.05, noise=PoseNoise(position_std=0.0)).generate(
        _truth, 1.0
    )
    assert len(trace) == 31
    np.testing.assert_allclose(trace.capture_times, np.arange(31) / 30.0)
    np.testing.assert_allclose(trace.arrival_times - trace.capture_times, 0.05)
    np.testing.assert_allclose(trace.T_body_object, trace.T_true, atol=1e-15)
    np.testing.assert_allclose(trace.T_true, _truth(trace.capture_times))
    assert not trace.received.flags.writeable and not trace.T_body_object.flags.writeable


def test_latest_picks_the_newest_arrived_received_estimate_like_a_brute_force_search() -> None:
    stream = EstimateStream(rate=20.0, latency=0.07, dropout=0.3, seed=9)
    trace = stream.generate(_truth, 5.0)
    t = np.random.default_rng(2).uniform(-0.5, 5.5, 300)
    brute = np.array(
        [
            max(
                (i for i in range(len(trace)) if trace.received[i] and trace.arrival_times[i] <= x),
                default=-1,
            )
            for x in t
        ]
    )
    np.testing.assert_array_equal(trace.latest(t), brute)
    age = trace.age(t)
    ok = brute >= 0
    np.testing.assert_allclose(age[ok], t[ok] - trace.capture_times[brute[ok]])
    assert np.all(np.isinf(age[~ok]))


def test_without_drop_outs_the_estimate_age_stays_between_latency_and_latency_plus_a_frame() -> (
    None
):
    trace = EstimateStream(rate=30.0, latency=0.04).generate(_truth, 3.0)
    age = trace.age(np.linspace(0.05, 3.0, 500))
    assert np.all(age >= 0.04 - 1e-12) and np.all(age < 0.04 + 1.0 / 30.0 + 1e-12)


def test_independent_drop_outs_lose_the_configured_fraction_without_correlation() -> None:
    trace = EstimateStream(rate=100.0, dropout=0.2, seed=3).generate(_truth, 300.0)
    lost = ~trace.received
    assert abs(lost.mean() - 0.2) < 0.01
    assert abs(np.corrcoef(lost[:-1], lost[1:])[0, 1]) < 0.03


def test_bursty_drop_outs_keep_the_fraction_and_the_mean_burst_length() -> None:
    trace = EstimateStream(rate=100.0, dropout=0.2, dropout_burst=8.0, seed=3).generate(
        _truth, 600.0
    )
    lost = ~trace.received
    assert abs(lost.mean() - 0.2) < 0.03
    assert abs(_runs(lost).mean() - 8.0) < 0.6
    assert np.corrcoef(lost[:-1], lost[1:])[0, 1] > 0.8  # 1 − 1/L ≈ 0.875 for a Markov chain


def test_blackouts_lose_every_frame_inside_the_window() -> None:
    trace = EstimateStream(rate=30.0, latency=0.03, blackouts=((1.0, 1.5),)).generate(_truth, 3.0)
    inside = (trace.capture_times >= 1.0) & (trace.capture_times <= 1.5)
    assert not trace.received[inside].any() and trace.received[~inside].all()
    last_before = trace.capture_times[~inside & (trace.capture_times < 1.0)].max()
    np.testing.assert_allclose(trace.age(1.5), 1.5 - last_before)


def test_estimates_are_deterministic_under_a_seed() -> None:
    kw = {
        "noise": PoseNoise(position_std=0.005, rotation_std=0.01),
        "dropout": 0.1,
        "dropout_burst": 3.0,
    }
    a = EstimateStream(seed=5, **kw).generate(_truth, 2.0)  # type: ignore[arg-type]
    b = EstimateStream(seed=5, **kw).generate(_truth, 2.0)  # type: ignore[arg-type]
    c = EstimateStream(seed=6, **kw).generate(_truth, 2.0)  # type: ignore[arg-type]
    np.testing.assert_array_equal(a.T_body_object, b.T_body_object)
    np.testing.assert_array_equal(a.received, b.received)
    assert not np.allclose(a.T_body_object, c.T_body_object)


def test_estimate_noise_in_a_stream_matches_its_pose_noise() -> None:
    trace = EstimateStream(rate=100.0, noise=PoseNoise(position_std=0.005), seed=1).generate(
        _truth, 100.0
    )
    d = trace.T_body_object[:, :3, 3] - trace.T_true[:, :3, 3]
    np.testing.assert_allclose(d.std(axis=0), 0.005, rtol=0.05)


def test_bad_stream_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="dropout"):
        EstimateStream(dropout=1.0)
    with pytest.raises(ConfigError, match="dropout_burst"):
        EstimateStream(dropout=0.8, dropout_burst=2.0)  # bursts this short cannot lose 80 %
    with pytest.raises(ConfigError, match="rate"):
        EstimateStream(rate=0.0)
    with pytest.raises(ConfigError, match="truth"):
        EstimateStream().generate(lambda t: np.eye(4), 1.0)


# --- ArmLag ---------------------------------------------------------------------------------------


def test_the_lag_step_response_is_one_minus_exp_for_any_step_sizes() -> None:
    lag = ArmLag(time_constant=0.08)
    dts = np.random.default_rng(4).uniform(0.001, 0.04, 60)  # 25 Hz to 1 kHz, mixed
    q, t, qs = np.zeros(4), 0.0, []
    for dt in dts:
        q = lag.step(q, np.ones(4), dt)
        t += dt
        qs.append(q[0])
    times = np.cumsum(dts)
    np.testing.assert_allclose(qs, 1.0 - np.exp(-times / 0.08), atol=1e-12)
    np.testing.assert_allclose(lag.step_response(times), qs, atol=1e-12)
    np.testing.assert_allclose(lag.step_response(0.08), 1.0 - np.exp(-1.0))


def test_the_lag_matches_an_ode_solver_for_a_changing_command() -> None:
    lag, dt = ArmLag(time_constant=0.05), 0.01
    cmds = np.sin(np.arange(50) * 0.2)[:, None] * np.array([1.0, -0.5])
    q = np.array([0.3, 0.0])
    y = q.copy()
    for c in cmds:
        q = lag.step(q, c, dt)
        y = solve_ivp(lambda _t, x, c=c: (c - x) / 0.05, (0.0, dt), y, rtol=1e-10, atol=1e-12).y[
            :, -1
        ]
    np.testing.assert_allclose(q, y, atol=1e-8)


def test_zero_time_constant_follows_the_command_at_once() -> None:
    np.testing.assert_array_equal(
        ArmLag(time_constant=0.0).step([0.0, 1.0], [2.0, -1.0], 0.01), [2.0, -1.0]
    )


def test_the_gripper_closes_linearly_in_its_closing_time_and_opens_in_its_opening_time() -> None:
    lag = ArmLag(closing_time=0.3, opening_time=0.1)
    c = np.zeros(2)
    trace = []
    for _ in range(40):
        c = lag.gripper_step(c, [True, False], 0.01)
        trace.append(c.copy())
    trace_arr = np.array(trace)
    np.testing.assert_allclose(trace_arr[:30, 0], np.arange(1, 31) / 30.0, atol=1e-12)
    assert np.all(trace_arr[29:, 0] == 1.0) and np.all(trace_arr[:, 1] == 0.0)
    c = np.ones(1)
    for _ in range(5):
        c = lag.gripper_step(c, False, 0.01)
    np.testing.assert_allclose(c, [0.5], atol=1e-12)
    np.testing.assert_array_equal(ArmLag(closing_time=0.0).gripper_step(0.0, True, 0.001), 1.0)


def test_bad_lag_settings_and_steps_are_refused() -> None:
    with pytest.raises(ConfigError, match="time_constant"):
        ArmLag(time_constant=-1.0)
    with pytest.raises(ConfigError, match="dt"):
        ArmLag().step(0.0, 1.0, -0.01)


def test_exp_so3_inverts_log_so3() -> None:
    v = np.random.default_rng(8).normal(0.0, 1.0, (100, 3))
    v = (
        v
        / np.linalg.norm(v, axis=1, keepdims=True)
        * np.random.default_rng(9).uniform(0, 3.0, (100, 1))
    )
    np.testing.assert_allclose(log_so3(exp_so3(v)), v, atol=1e-9)
    np.testing.assert_allclose(exp_so3(np.zeros(3)), np.eye(3))


def test_arrivals_per_tick_partition_the_received_estimates() -> None:
    trace = EstimateStream(rate=30.0, latency=0.045, dropout=0.25, seed=4).generate(_truth, 4.0)
    ticks = np.arange(0.0, 4.2, 1.0 / 90.0)  # a 90 Hz loop over a 30 Hz camera
    got = np.concatenate([trace.arrived_between(a, b) for a, b in zip(ticks[:-1], ticks[1:])])
    np.testing.assert_array_equal(got, np.flatnonzero(trace.received))
    # the newest arrival of a tick is what latest() reports at its end
    for a, b in zip(ticks[:-1], ticks[1:]):
        idx = trace.arrived_between(a, b)
        if idx.size:
            assert trace.latest(b) == idx[-1]


def test_a_trace_without_any_received_frame_never_has_an_estimate() -> None:
    trace = EstimateStream(blackouts=((0.0, 10.0),)).generate(_truth, 1.0)
    np.testing.assert_array_equal(trace.latest([0.5, 2.0]), [-1, -1])
    assert trace.latest(0.5) == -1 and np.isinf(trace.age(0.5))
    assert trace.arrived_between(0.0, 5.0).size == 0
