"""formation.frame: course (issue 10): the DES slots turn with the leader's course, with the
rotational feed-forward; 'fixed' stays the paper's law. Offline, in memory."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gcs_formation.laws.base import LawInput, LeaderSample
from gcs_formation.laws.des_follower import DesFollowerLaw
from gcs_formation.laws.leader_frame import LeaderFrame, course_yaw_rad
from gcs_formation.metrics import min_pairwise_separation_m
from gcs_formation.mission.loader import load_mission
from gcs_formation.mission.schema import Mission
from gcs_formation.mission.schema_leader import StagesProfile
from gcs_formation.mission.shapes import shape_offsets_frd
from gcs_formation.simulate import simulate

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def test_the_frame_follows_a_steady_turn_and_learns_its_rate() -> None:
    frame = LeaderFrame(0.0, 2, period_s=0.01, min_speed_m_s=0.5, rate_filter_s=0.5)
    omega = 0.2  # rad/s
    for k in range(1000):  # 10 s
        psi = omega * 0.01 * k
        frame.update(np.array([np.exp(1j * psi), 2.0 * np.exp(1j * psi)]))
    assert frame.yaw_rad == pytest.approx([omega * 9.99] * 2)
    assert frame.rate_rad_s == pytest.approx([omega] * 2, rel=1e-6)


def test_the_first_course_sets_the_yaw_without_a_rate_and_slow_leaders_hold_it() -> None:
    frame = LeaderFrame(math.pi / 2, 1, period_s=0.01, min_speed_m_s=0.5, rate_filter_s=0.5)
    frame.update(np.array([0.3 + 0.0j]))  # too slow: no course
    assert (frame.yaw_rad[0], frame.rate_rad_s[0]) == (math.pi / 2, 0.0)
    frame.update(np.array([1.0 + 0.0j]))  # first course: North, taken at once
    assert (frame.yaw_rad[0], frame.rate_rad_s[0]) == (0.0, 0.0)
    frame.update(np.array([0.0 + 1.0j]))  # a 90 degree step in one sample
    assert frame.yaw_rad[0] == pytest.approx(math.pi / 2)
    assert frame.rate_rad_s[0] == pytest.approx((math.pi / 2 / 0.01) * 0.01 / 0.51)
    frame.update(np.array([0.0 + 0.1j]))  # hovering: holds, stops turning
    assert (frame.yaw_rad[0], frame.rate_rad_s[0]) == (pytest.approx(math.pi / 2), 0.0)


def test_course_yaw_of_a_recording_holds_below_the_speed_and_wraps() -> None:
    vel = np.array([[0.1, 0, 0], [0, 1, 0], [0.2, 0.1, 0], [-1, -1e-9, 0], [-1, 1e-9, 0]])
    assert course_yaw_rad(vel, 0.25, 0.5) == pytest.approx(
        [0.25, math.pi / 2, math.pi / 2, -math.pi, math.pi]
    )


def _diamond(frame: str, **update: object) -> Mission:
    m = load_mission(MISSIONS / "diamond.yaml")
    return m.model_copy(update={"formation": m.formation.model_copy(update={"frame": frame}), **update})


def _slot_error_about_the_course(m: Mission) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time (K,) [s], each follower's distance from its slot turned with the leader's true
    course (K, 3) [m], computed from the recording alone, and the law's own error (K, 3)."""
    rec = simulate(m).recording
    shape = load_mission(MISSIONS / "diamond.yaml").formation.shape
    offsets = shape_offsets_frd(shape, 3)[:, :2]  # type: ignore[arg-type]
    psi = course_yaw_rad(rec.leader_vel_ned_m_s, math.pi / 2, 0.5)
    turned = np.exp(1j * psi)[:, None] * (offsets[:, 0] + 1j * offsets[:, 1])[None, :]
    slot = rec.leader_pos_ned_m[:, None, 0] + 1j * rec.leader_pos_ned_m[:, None, 1] + turned
    pos = rec.pos_ned_m[:, 1:, 0] + 1j * rec.pos_ned_m[:, 1:, 1]
    return rec.t_s, np.abs(pos - slot), rec.formation_error_m[:, 1:]


def test_on_the_circle_the_diamond_turns_with_the_leader() -> None:
    """B-T2's 90 m circle at 1 m/s. Against slots turned with the leader: 0.012 m from 60 s
    (fixed frame, the paper's: 24.7 m; course frame without the omega x r feed-forward 1.10 m)."""
    t, err, law_err = _slot_error_about_the_course(_diamond("course"))
    assert err[t >= 60.0].max() <= 0.02
    # the law's own formation error is the same measure
    np.testing.assert_allclose(law_err, err, atol=1e-9)
    t, err, _ = _slot_error_about_the_course(_diamond("fixed"))
    assert err[t >= 60.0].max() >= 20.0


@pytest.mark.parametrize(
    ("separation", "back_under_1_m_s", "closest_m", "late_max_m"),
    [("on", (20.5, 22.5), (2.0, 2.1), 1.4), ("off", (16.0, 18.0), (0.8, 1.0), 0.6)],
)
def test_after_a_sudden_90_degree_turn_the_diamond_reforms_about_the_new_course(
    separation: str,
    back_under_1_m_s: tuple[float, float],
    closest_m: tuple[float, float],
    late_max_m: float,
) -> None:
    """3 m/s East, then North at 30 s: the slots jump 90 degrees about the leader (28 m for the
    rear one). With the paper's saturation (V_m 3 m/s, D_m 15 m) the followers are back under
    1 m after 16.9 s with the shield off, but two of them pass 0.88 m apart; with the shield
    at 2 m they keep 2.02 m and are back after 21.4 s. The fixed frame stays 28.3 m off."""
    profile = StagesProfile.model_validate(
        {
            "kind": "stages",
            "stages": [
                {"until_s": 30.0, "velocity_ned_m_s": [0.0, 3.0, 0.0]},
                {"until_s": None, "velocity_ned_m_s": [3.0, 0.0, 0.0]},
            ],
        }
    )
    m = load_mission(MISSIONS / "diamond.yaml")
    update = {
        "leader": m.leader.model_copy(update={"profile": profile}),
        "timing": m.timing.model_copy(update={"duration_s": 60.0}),
        "safety": m.safety.model_copy(update={"min_separation_m": 2.0, "separation": separation}),
    }
    mission = _diamond("course", **update)
    t, err, _ = _slot_error_about_the_course(mission)
    worst = err.max(axis=1)
    assert worst[(t > 20.0) & (t < 30.0)].max() <= 0.15  # straight at 3 m/s: 0.128 m
    late = np.nonzero((t >= 30.0) & (worst > 1.0))[0]
    assert back_under_1_m_s[0] <= t[late[-1]] - 30.0 <= back_under_1_m_s[1]
    assert worst[t >= 50.0].max() <= late_max_m  # 0.52 m off, 1.33 m with the shield
    closest = min_pairwise_separation_m(simulate(mission).recording.pos_ned_m)
    assert closest_m[0] <= closest <= closest_m[1]


def test_course_frame_yaws_the_followers_with_the_leader() -> None:
    m = _diamond("course")
    law = DesFollowerLaw.from_mission(m)
    pos = np.array([[0.0, 0.0, -10], [-20.0, 0.0, -10], [-10.0, 10.0, -10], [-10.0, -10.0, -10]])
    out = None
    for k in range(3):
        leader = LeaderSample(np.array([0.0, 0.0, -10.0]), np.array([2.0, 0.0, 0.0]), np.zeros(3))
        inp = LawInput(
            k * 0.01, pos, np.zeros((4, 3)), leader, np.ones(4, dtype=bool), np.ones((4, 4), dtype=bool)
        )
        out = law.step(inp)
    assert out is not None and out.yaw_rad is not None
    # the leader flies North (course 0) where the mission has it yaw 90 degrees: every follower
    # keeps its yaw relative to the leader (all 90 in diamond.yaml), so yaws 0
    assert np.isnan(out.yaw_rad[0])
    np.testing.assert_allclose(out.yaw_rad[1:], 0.0, atol=1e-12)


def _spin_on_the_spot(frame: str, lost_from_s: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The diamond's followers as perfect vehicles (position += setpoint x T) behind a leader
    hovering at the origin and turning on the spot at 0.2 rad/s, its heading reported (and
    its data lost from ``lost_from_s``: what it then says is stale, frozen). Returns time
    (K,), each follower's distance from its slot turned with the leader's heading (K, 3) [m]
    and the law's own error of it (K, 3)."""
    m = _diamond(frame)
    law = DesFollowerLaw.from_mission(m)
    period_s, omega = m.timing.law_period_s, 0.2
    offsets = shape_offsets_frd(m.formation.shape, 3)[:, :2]  # type: ignore[arg-type]
    body = offsets[:, 0] + 1j * offsets[:, 1]
    start = np.exp(1j * math.pi / 2) * body  # in their slots
    pos = np.column_stack([np.r_[0.0, start.real], np.r_[0.0, start.imag], np.full(4, -10.0)])
    t_all, err, law_err = [], [], []
    for k in range(int(40.0 / period_s)):
        t = k * period_s
        heading = math.pi / 2 + omega * t  # diamond.yaml's leader faces East at first
        heard = t < lost_from_s
        said, rate = (heading, omega) if heard else (math.pi / 2 + omega * lost_from_s, 0.0)
        leader = LeaderSample(np.array([0.0, 0.0, -10.0]), np.zeros(3), np.zeros(3), said, rate)
        link = np.full(4, heard)
        out = law.step(LawInput(t, pos, np.zeros((4, 3)), leader, link, np.ones((4, 4), dtype=bool)))
        slot = np.exp(1j * heading) * body
        t_all.append(t)
        err.append(np.abs(pos[1:, 0] + 1j * pos[1:, 1] - slot))
        law_err.append(
            law.formation_error_m(
                np.array([t]),
                pos[None],
                np.zeros((1, 4, 3)),
                leader.pos_ned_m[None],
                np.zeros((1, 3)),
                np.array([heading]),
            )[0, 1:]
        )
        pos = pos + np.nan_to_num(out.vel_sp_ned_m_s) * period_s
    return np.array(t_all), np.array(err), np.array(law_err)


def test_heading_frame_takes_the_slots_round_a_leader_turning_on_the_spot() -> None:
    """formation.frame: heading. A leader that turns without moving has no course: the course
    frame keeps the slots where they were (8 rad later they are 14-20 m off); the heading
    frame turns them with the reported heading, and the slots' rotation (4 m/s for the rear
    one) is fed forward: 0.014 m off."""
    t, err, law_err = _spin_on_the_spot("heading")
    assert err.max() <= 0.05 and err[t >= 10.0].max() <= 0.02
    np.testing.assert_allclose(law_err, err, atol=1e-9)  # the law measures the same
    t, err, _ = _spin_on_the_spot("course")
    assert err[t >= 20.0].max() >= 20.0


def test_heading_frame_turns_on_at_the_last_rate_while_the_leader_is_not_heard() -> None:
    """The leader's data lost from 20 s (its stale heading frozen): each follower's frame
    turns on at the rate it last heard (the leader model's turn), not with the stale
    heading, so the diamond keeps turning with the leader (4 rad in the 20 s of loss)."""
    t, err, _ = _spin_on_the_spot("heading", lost_from_s=20.0)
    assert err[t >= 20.0].max() <= 0.02


class _Events:
    def __init__(self) -> None:
        self.written: list[tuple[str, float, dict[str, object]]] = []

    def write(self, name: str, t_s: float, **fields: object) -> None:
        self.written.append((name, t_s, fields))


@pytest.mark.parametrize(
    ("frame", "leader_yaw", "warned"),
    [("heading", math.nan, True), ("heading", 1.0, False), ("course", math.nan, False)],
)
def test_fly_says_when_a_heading_frame_has_no_heading_to_turn_with(
    frame: str, leader_yaw: float, warned: bool
) -> None:
    """At the formation's start, behind a leader that has reported no heading, the event
    ``no_leader_heading`` (printed on the console) says the slots turn with its course."""
    from gcs_formation.orchestrator.phases import FlightPhases
    from gcs_formation.orchestrator.sensing import FleetObservation

    class Flight:
        def __init__(self) -> None:
            self.mission = _diamond(frame)
            self.ids = list(self.mission.vehicle_ids)
            self.events = _Events()

        def _observe(self, now_s: float) -> FleetObservation:
            n = len(self.ids)
            yaw = np.full(n, leader_yaw) if frame == "heading" else None
            return FleetObservation(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n), yaw, None)

    flight = Flight()
    FlightPhases._warn_without_leader_heading(flight, 0.0)  # type: ignore[arg-type]
    names = [name for name, _, _ in flight.events.written]
    assert names == (["no_leader_heading"] if warned else [])
    if warned:
        assert flight.events.written[0][2]["vehicle"] == flight.mission.leader.vehicle_id
