"""Mission state machines and the coordinator (paper §5, Figs. 6–7)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graspkit.errors import ConfigError, InvalidSignal, UnknownNameError
from graspkit.mission import (
    MACHINES,
    REACTIONS,
    ROUTES,
    ArmsMachine,
    ArmsState,
    GlobalState,
    Mission,
    MissionConfig,
    PlannerState,
    Signal,
    StateMachine,
    UavMachine,
    UavState,
    VisionState,
    mission_tables_markdown,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "mission.md"

ROWS = [
    pytest.param(cls, state, signal, target, id=f"{cls.name}-{state.value}-{signal.value}")
    for cls in MACHINES
    for (state, signal), target in cls.table.items()
]
INVALID = [
    pytest.param(cls, state, signal, id=f"{cls.name}-{state.value}-{signal.value}")
    for cls in MACHINES
    for state in cls.states()
    for signal in Signal
    if (state, signal) not in cls.table
]

# the paper's nominal mission, as (signal, time) the simulator would emit
NOMINAL = [
    (Signal.START, 0.0),
    (Signal.TAKE_OFF_DONE, 2.0),
    (Signal.REACHED, 6.0),
    (Signal.FOUND, 7.0),
    (Signal.GRASPS_READY, 7.3),
    (Signal.NEAR, 8.0),
    (Signal.IN_APPROACH, 9.0),
    (Signal.GRASPED, 9.5),
    (Signal.LANDED, 15.0),
]
# detours through the states the nominal run passes quickly: lost and re-found, unreachable
DETOUR = [
    (Signal.START, 0.0),
    (Signal.TAKE_OFF_DONE, 2.0),
    (Signal.FOUND, 3.0),
    (Signal.LOST, 3.5),
    (Signal.FOUND, 4.0),
    (Signal.GRASPS_READY, 4.1),
    (Signal.NEAR, 4.5),
    (Signal.UNREACHABLE, 5.0),
    (Signal.E_STOP, 5.5),
    (Signal.RESET, 6.0),
    (Signal.LAND, 7.0),
]


def _run(sequence: list[tuple[Signal, float]], **config: object) -> Mission:
    m = Mission(MissionConfig(**config))  # type: ignore[arg-type]
    for signal, t in sequence:
        m.step(t, estimate=True)
        m.emit(signal, t)
    return m


@pytest.mark.parametrize(("cls", "state", "signal", "target"), ROWS)
def test_every_table_row_moves_the_machine_to_its_next_state(
    cls: type[StateMachine], state: object, signal: Signal, target: object
) -> None:
    m = cls(state=state)  # type: ignore[arg-type]
    tr = m.handle(signal, 1.0)
    assert tr.accepted and m.state is target
    assert (tr.from_state, tr.to_state, tr.signal, tr.t) == (state, target, signal, 1.0)
    assert m.history == (tr,)


@pytest.mark.parametrize(("cls", "state", "signal"), INVALID)
def test_an_invalid_signal_is_ignored_and_reported_as_not_accepted(
    cls: type[StateMachine], state: object, signal: Signal
) -> None:
    m = cls(state=state)  # type: ignore[arg-type]
    tr = m.handle(signal, 0.5)
    assert not tr.accepted and not tr.changed
    assert m.state is state and m.history == (tr,)


@pytest.mark.parametrize(("cls", "state", "signal"), INVALID)
def test_an_invalid_signal_raises_in_strict_mode_and_changes_nothing(
    cls: type[StateMachine], state: object, signal: Signal
) -> None:
    m = cls(strict=True, state=state)  # type: ignore[arg-type]
    with pytest.raises(InvalidSignal) as err:
        m.handle(signal, 0.5)
    assert err.value.machine == cls.name and err.value.signal == signal.value
    assert set(err.value.valid) == {s.value for s in cls.valid_signals(state)}  # type: ignore[arg-type]
    assert m.state is state and m.history == ()


def test_e_stop_has_a_row_from_every_arms_state() -> None:
    for state in ArmsState:
        assert ArmsMachine.table[(state, Signal.E_STOP)] is ArmsState.EMERGENCY_STOP
    assert ArmsMachine.valid_signals(ArmsState.EMERGENCY_STOP) == {Signal.E_STOP, Signal.RESET}


def test_an_unknown_initial_state_names_the_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match="take_off"):
        UavMachine(state="flying")


def test_time_running_backwards_is_refused() -> None:
    m = Mission()
    m.emit(Signal.START, 1.0)
    with pytest.raises(ConfigError, match="backwards"):
        m.emit(Signal.TAKE_OFF_DONE, 0.5)
    with pytest.raises(ConfigError, match="finite"):
        m.step(float("nan"))


def test_the_nominal_mission_runs_from_idle_to_landed() -> None:
    m = Mission(MissionConfig(waypoint=(4.0, 0.0, 2.0)))
    expected = [
        {"global": "approaching", "uav": "take_off", "vision": "searching", "planner": "idle", "arms": "idle"},
        {"global": "approaching", "uav": "waypoint", "vision": "searching", "planner": "idle", "arms": "idle"},
        {"global": "approaching", "uav": "hover", "vision": "searching", "planner": "idle", "arms": "idle"},
        {"global": "grasping", "uav": "tracking", "vision": "found", "planner": "computing_grasps", "arms": "idle"},
        {"global": "grasping", "uav": "tracking", "vision": "found", "planner": "servoing", "arms": "idle"},
        {"global": "grasping", "uav": "tracking", "vision": "found", "planner": "approaching", "arms": "moving"},
        {"global": "grasping", "uav": "tracking", "vision": "found", "planner": "grasping", "arms": "moving"},
        {"global": "homing", "uav": "landing", "vision": "idle", "planner": "done", "arms": "holding"},
        {"global": "done", "uav": "idle", "vision": "idle", "planner": "done", "arms": "holding"},
    ]  # fmt: skip
    for (signal, t), states in zip(NOMINAL, expected, strict=True):
        m.step(t, estimate=True)
        m.emit(signal, t)
        assert m.states == states, signal
    assert m.done and m.dropped == ()
    assert all(tr.accepted for tr in m.history)
    times = [tr.t for tr in m.history]
    assert times == sorted(times)
    np.testing.assert_array_equal(m.uav.waypoint, [4.0, 0.0, 2.0])


def test_near_before_the_grasps_are_ready_is_latched_until_the_planner_can_take_it() -> None:
    m = _run(NOMINAL[:4])
    m.emit(Signal.NEAR, 7.1)
    assert m.planner.state is PlannerState.COMPUTING_GRASPS
    assert [d.machine for d in m.dropped] == ["planner"]
    m.emit(Signal.GRASPS_READY, 7.2)
    assert m.planner.state is PlannerState.APPROACHING and m.arms.state is ArmsState.MOVING


def test_unreachable_returns_to_servoing_and_the_next_grasp_is_approached_again() -> None:
    m = _run(NOMINAL[:6])
    trs = m.emit(Signal.UNREACHABLE, 8.5)
    path = [(tr.machine, tr.from_state.value, tr.to_state.value) for tr in trs]
    assert path[:2] == [
        ("planner", "approaching", "servoing"),
        ("planner", "servoing", "approaching"),
    ]


def test_losing_the_object_sends_the_uav_to_hover_and_the_planner_to_servoing() -> None:
    m = _run(NOMINAL[:6])
    m.emit(Signal.LOST, 8.5)
    assert (m.vision.state, m.uav.state, m.planner.state) == (
        VisionState.LOST,
        UavState.HOVER,
        PlannerState.SERVOING,
    )
    assert m.global_.state is GlobalState.GRASPING
    m.emit(Signal.FOUND, 9.0)
    assert m.uav.state is UavState.TRACKING
    assert m.planner.state is PlannerState.SERVOING  # a fresh track needs a fresh `near`
    m.emit(Signal.NEAR, 9.2)
    assert m.planner.state is PlannerState.APPROACHING


def _prefixes() -> list[tuple[str, list[tuple[Signal, float]]]]:
    out = []
    for name, seq in (("nominal", NOMINAL), ("detour", DETOUR)):
        out += [(f"{name}[:{k}]", seq[:k]) for k in range(len(seq) + 1)]
    return out


PREFIXES = _prefixes()


def test_the_e_stop_scenarios_visit_every_state_of_every_machine() -> None:
    seen: dict[str, set[str]] = {cls.name: set() for cls in MACHINES}
    for _, seq in PREFIXES:
        m = _run(seq)
        for tr in m.history:
            seen[tr.machine].add(tr.to_state.value)
        seen["arms"].add(m.arms.state.value)
        for name, state in m.states.items():
            seen[name].add(state)
    assert seen == {cls.name: {s.value for s in cls.states()} for cls in MACHINES}


@pytest.mark.parametrize(("name", "seq"), PREFIXES, ids=[p[0] for p in PREFIXES])
def test_e_stop_stops_the_arms_in_the_same_tick_and_holds_the_uav(
    name: str, seq: list[tuple[Signal, float]]
) -> None:
    m = _run(seq)
    airborne = m.uav.state is not UavState.IDLE
    t = 20.0
    trs = m.emit(Signal.E_STOP, t)
    assert m.arms.state is ArmsState.EMERGENCY_STOP
    assert trs[0].machine == "arms" and trs[0].accepted and trs[0].t == t
    # hovering needs the UAV in the air; on the ground it stays idle
    assert m.uav.state is (UavState.HOVER if airborne else UavState.IDLE)
    assert not m.arms_should_home(t + 10.0)  # the watchdog never moves e-stopped arms
    for signal in (Signal.MOVE, Signal.HOME, Signal.GRASPED, Signal.SETTLED):
        m.emit(signal, t)
        assert m.arms.state is ArmsState.EMERGENCY_STOP
    m.emit(Signal.RESET, t + 1.0)
    assert m.arms.state is ArmsState.IDLE


def test_reset_after_an_e_stop_resumes_tracking_while_the_object_is_in_view() -> None:
    m = _run(NOMINAL[:6])
    m.emit(Signal.E_STOP, 8.1)
    assert m.uav.state is UavState.HOVER
    m.emit(Signal.RESET, 8.5)
    assert m.uav.state is UavState.TRACKING and m.arms.state is ArmsState.IDLE


def test_watchdog_sends_the_arms_home_when_estimates_stop_for_longer_than_its_timeout() -> None:
    m = _run(NOMINAL[:6])
    assert m.config.watchdog_timeout == 0.2
    assert m.planner.state is PlannerState.APPROACHING
    dt = 1.0 / 30.0
    t_last = 8.0 + 10 * dt
    for k in range(1, 11):
        assert m.step(8.0 + k * dt, estimate=True) == []
    assert not m.arms_should_home(t_last + 0.2)
    assert m.arms_should_home(t_last + 0.2 + 1e-6)
    trs = m.step(t_last + 0.21)  # the first tick past the timeout trips it, once
    assert [(tr.machine, tr.signal) for tr in trs] == [
        ("arms", Signal.HOME),
        ("planner", Signal.LOST),
    ]
    assert m.planner.state is PlannerState.SERVOING and m.arms.state is ArmsState.MOVING
    assert m.step(t_last + 0.3) == [] and m.watchdog_trips == [t_last + 0.21]
    assert m.arms_should_home(t_last + 0.3)
    # an estimate re-arms it and the latched `near` sends the planner back to approaching
    trs = m.step(t_last + 0.35, estimate=True)
    assert not m.arms_should_home(t_last + 0.35)
    assert m.planner.state is PlannerState.APPROACHING


def test_watchdog_stays_quiet_before_servoing_and_after_the_grasp() -> None:
    m = _run(NOMINAL[:4])  # computing grasps
    assert not m.arms_should_home(100.0)
    m = _run(NOMINAL[:8])  # holding the object
    assert not m.arms_should_home(100.0)


def test_a_custom_watchdog_timeout_is_used_and_validated() -> None:
    m = _run(NOMINAL[:6], watchdog_timeout=0.5)
    assert not m.arms_should_home(8.0 + 0.45)
    assert m.arms_should_home(8.0 + 0.55)
    with pytest.raises(ConfigError, match="watchdog_timeout"):
        MissionConfig(watchdog_timeout=0.0)
    with pytest.raises(ConfigError, match="waypoint"):
        MissionConfig(waypoint=(1.0, 2.0))  # type: ignore[arg-type]


def test_a_strict_mission_refuses_a_signal_as_a_whole() -> None:
    m = Mission(MissionConfig(strict=True))
    with pytest.raises(InvalidSignal, match="uav machine in state .idle.*valid signals: take_off"):
        m.emit(Signal.LANDED, 0.0)
    assert m.history == () and set(m.states.values()) == {"idle"}
    m.emit(Signal.START, 0.0)
    assert m.global_.state is GlobalState.APPROACHING


def test_a_lenient_mission_records_an_invalid_external_signal() -> None:
    m = Mission()
    trs = m.emit("grasped", 0.0)
    assert [(tr.machine, tr.accepted) for tr in trs] == [("planner", False)]
    assert m.planner.history == tuple(trs)


def test_every_signal_has_a_route_and_reactions_name_real_machines() -> None:
    names = {cls.name for cls in MACHINES}
    assert set(ROUTES) == set(Signal)
    assert all(set(ms) <= names for ms in ROUTES.values())
    for (machine, signal), sends in REACTIONS.items():
        cls = next(c for c in MACHINES if c.name == machine)
        assert any(sig is signal for (_, sig) in cls.table), (machine, signal)
        assert {target for target, _ in sends} <= names


def test_the_mission_doc_embeds_the_generated_tables() -> None:
    text = mission_tables_markdown()
    for cls in MACHINES:
        assert f"### {cls.name}" in text and "stateDiagram-v2" in text
        for (state, signal), target in cls.table.items():
            assert f"| `{state.value}` | `{signal.value}` | `{target.value}` |" in text
    assert text in DOC.read_text(), "regenerate docs/mission.md: python scripts/gen_mission_doc.py"


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(list(Signal)), st.booleans()), max_size=40))
def test_after_any_signal_sequence_an_e_stop_stops_the_arms_and_holds_the_uav(
    events: list[tuple[Signal, bool]],
) -> None:
    m = Mission(MissionConfig(waypoint=(1.0, 0.0, 2.0)))
    for k, (signal, estimate) in enumerate(events):
        t = 0.1 * k
        m.step(t, estimate=estimate)
        for tr in m.emit(signal, t):
            assert tr.to_state in type(tr.from_state)  # states stay within their machine
    airborne = m.uav.state is not UavState.IDLE
    trs = m.emit(Signal.E_STOP, 0.1 * len(events))
    assert trs[0].machine == "arms" and m.arms.state is ArmsState.EMERGENCY_STOP
    assert m.uav.state is (UavState.HOVER if airborne else UavState.IDLE)
    assert not m.arms_should_home(1e9)
    times = [tr.t for tr in m.history]
    assert times == sorted(times)


def test_signals_from_a_monitor_thread_interleave_safely_with_the_loop() -> None:
    m = _run(NOMINAL[:6])
    stop = threading.Event()

    def monitor() -> None:
        while not stop.is_set():
            m.emit(Signal.UNREACHABLE)  # stamped with the loop's current time

    def switches() -> int:
        return sum(tr.signal is Signal.UNREACHABLE and tr.accepted for tr in m.planner.history)

    th = threading.Thread(target=monitor)
    th.start()
    deadline = time.monotonic() + 10.0
    k = 0
    try:
        while (k < 2000 or switches() < 10) and time.monotonic() < deadline:
            k += 1
            m.step(8.0 + k * 1e-3, estimate=True)
    finally:
        stop.set()
        th.join()
    # every switch went back to servoing and straight on to approaching (near is latched)
    assert switches() >= 10
    assert m.planner.state is PlannerState.APPROACHING
    times = [tr.t for tr in m.history]
    assert times == sorted(times)


def test_an_unknown_signal_name_lists_the_valid_ones() -> None:
    with pytest.raises(UnknownNameError, match="e_stop"):
        Mission().emit("explode", 0.0)
    assert Mission().time == 0.0
