"""Steps of a vehicle's set-up and choreography, each resent until its effect is seen.

A :class:`VehiclePlan` is one vehicle's list of steps; the runner advances every vehicle's
plan on one loop, so a fleet-wide phase (streams, parameters, mode, arm, take off) runs for
all vehicles at once. Nothing is trusted to arrive once: a lossy link drops commands and
their acknowledgements alike, so every step sends again, with backoff, until it sees the
*effect* (the mode in the HEARTBEAT, the parameter read back, the stream arriving at its
rate), and fails after its timeout quoting what the vehicle said (its last STATUSTEXT).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from gcs_formation.autopilots.base import CommandSpec, StreamRequest
from gcs_formation.autopilots.mavlink_ids import MAV_RESULT_ACCEPTED, MAV_RESULT_NAMES
from gcs_formation.errors import VehicleCommandError
from gcs_formation.mavlink.vehicle import VehicleSession

RUNNING, DONE = "running", "done"

#: resends back off from the first to the last interval, doubling [s]
FIRST_RESEND_S, MAX_RESEND_S = 0.5, 4.0
#: a stream counts as arriving at its rate from this fraction of the requested rate (a
#: lossy link delivers a fraction of what is sent: 30 % loss leaves 0.7)
STREAM_RATE_FRACTION = 0.5


class _Resender:
    """When to send again: now, then after 0.5, 1, 2, 4, 4, ... s."""

    def __init__(self, now_s: float) -> None:
        self.next_s = now_s
        self.backoff_s = FIRST_RESEND_S
        self.sent = 0

    def due(self, now_s: float) -> bool:
        if now_s < self.next_s:
            return False
        self.sent += 1
        self.next_s = now_s + self.backoff_s
        self.backoff_s = min(2.0 * self.backoff_s, MAX_RESEND_S)
        return True


class Step:
    """One step of a vehicle's sequence. ``update`` returns RUNNING or DONE or raises."""

    describe = "step"

    def begin(self, now_s: float) -> None:
        self.started_s = now_s

    def update(self, v: VehicleSession, now_s: float) -> str:
        raise NotImplementedError

    @property
    def sends(self) -> int:
        """How many times this step sent its message (0: it sends nothing)."""
        resend = getattr(self, "resend", None)
        if isinstance(resend, dict):
            return sum(r.sent for r in resend.values())
        return resend.sent if isinstance(resend, _Resender) else 0


class CommandStep(Step):
    """Send a command until ``verify(vehicle)`` holds, retrying with backoff (0.5 -> 4 s)."""

    def __init__(
        self,
        spec: CommandSpec,
        verify: Callable[[VehicleSession], bool],
        timeout_s: float,
        accept_ack: bool = False,
        hint: Callable[[VehicleSession], str | None] | None = None,
    ) -> None:
        self.spec = spec
        self.hint = hint  # explains a failure the vehicle itself does not explain
        self.verify = verify
        self.timeout_s = timeout_s
        self.accept_ack = accept_ack  # an ACCEPTED ack is itself the verification
        self.describe = spec.purpose

    def begin(self, now_s: float) -> None:
        super().begin(now_s)
        self.resend = _Resender(now_s)
        self.last_result: int | None = None

    def update(self, v: VehicleSession, now_s: float) -> str:
        ack = v.acks.get(self.spec.command)
        if ack is not None:
            self.last_result = ack.result
            if self.accept_ack and ack.result == MAV_RESULT_ACCEPTED:
                return DONE
        if self.verify(v):
            return DONE
        if now_s - self.started_s > self.timeout_s:
            result = (
                MAV_RESULT_NAMES.get(self.last_result, "no acknowledgement")
                if self.last_result is not None
                else "no acknowledgement"
            )
            why = self.hint(v) if self.hint is not None else None
            raise VehicleCommandError(
                f"vehicle {v.vehicle_id}: '{self.spec.purpose}' not done after {self.timeout_s:g} s "
                f"({self.resend.sent} tries, last result {result})" + (f": {why}" if why else ""),
                command=self.spec.command,
                result=self.last_result,
                status_text=v.last_status_text(self.started_s),
            )
        if self.resend.due(now_s):
            v.send_command(self.spec)
        return RUNNING


class WaitStep(Step):
    """Wait until ``predicate(vehicle)``; fail after ``timeout_s`` quoting the vehicle."""

    def __init__(self, describe: str, predicate: Callable[[VehicleSession], bool], timeout_s: float) -> None:
        self.describe = describe
        self.predicate = predicate
        self.timeout_s = timeout_s

    def update(self, v: VehicleSession, now_s: float) -> str:
        if self.predicate(v):
            return DONE
        if now_s - self.started_s > self.timeout_s:
            raise VehicleCommandError(
                f"vehicle {v.vehicle_id}: {self.describe} not reached after {self.timeout_s:g} s",
                status_text=v.last_status_text(self.started_s),
            )
        return RUNNING


class DelayStep(Step):
    def __init__(self, describe: str, delay_s: float) -> None:
        self.describe = describe
        self.delay_s = delay_s

    def update(self, v: VehicleSession, now_s: float) -> str:
        return DONE if now_s - self.started_s >= self.delay_s else RUNNING


class ActionStep(Step):
    def __init__(self, describe: str, action: Callable[[VehicleSession], None]) -> None:
        self.describe = describe
        self.action = action

    def update(self, v: VehicleSession, now_s: float) -> str:
        self.action(v)
        return DONE


@dataclass
class VehiclePlan:
    """A vehicle's steps and where it is in them."""

    session: VehicleSession
    steps: list[Step]
    index: int = 0
    started: bool = False

    @property
    def done(self) -> bool:
        return self.index >= len(self.steps)

    def advance(self, now_s: float) -> Step | None:
        """Run the current step; returns a step that just finished (for the event log)."""
        if self.done:
            return None
        step = self.steps[self.index]
        if not self.started:
            step.begin(now_s)
            self.started = True
        if step.update(self.session, now_s) == DONE:
            self.index += 1
            self.started = False
            return step
        return None


class _RateMeter:
    """Arrival rate of one message id over a sliding window, from the session's counts."""

    def __init__(self, rate_hz: float) -> None:
        self.window_s = max(1.0, 2.5 / rate_hz)
        self.samples: deque[tuple[float, int]] = deque()

    def rate_hz(self, now_s: float, count: int) -> float | None:
        """The measured rate [Hz], or None until a whole window has been seen."""
        samples = self.samples
        samples.append((now_s, count))
        while len(samples) > 2 and now_s - samples[1][0] >= self.window_s:
            samples.popleft()
        t0, c0 = samples[0]
        if now_s - t0 < self.window_s:
            return None
        return (count - c0) / (now_s - t0)


class StreamsStep(Step):
    """Ask for every stream, each on its own schedule, until each arrives at its rate.

    ArduPilot answers every SET_MESSAGE_INTERVAL with a COMMAND_ACK of the same command
    id, whatever message it was for, so an acknowledgement cannot say which request it
    answers: only the message arriving at (a fraction of) its rate verifies a request.
    Requests are resent while their message is missing or slow (ArduPilot sends no
    position before its EKF has an origin, ~40 s after boot, whatever it acknowledged).
    """

    def __init__(self, requests: list[StreamRequest], timeout_s: float) -> None:
        self.requests = requests
        self.timeout_s = timeout_s
        self.describe = "streams " + ", ".join(f"{r.name} at {r.rate_hz:g} Hz" for r in requests)

    def begin(self, now_s: float) -> None:
        super().begin(now_s)
        self.pending = {r.msg_id: r for r in self.requests}
        self.resend = {r.msg_id: _Resender(now_s) for r in self.requests}
        self.meters = {r.msg_id: _RateMeter(r.rate_hz) for r in self.requests}
        self.measured: dict[int, float | None] = {}

    def update(self, v: VehicleSession, now_s: float) -> str:
        for msg_id, req in list(self.pending.items()):
            rate = self.meters[msg_id].rate_hz(now_s, v.message_counts.get(msg_id, 0))
            self.measured[msg_id] = rate
            if rate is not None and rate >= STREAM_RATE_FRACTION * req.rate_hz and self.resend[msg_id].sent:
                del self.pending[msg_id]
                continue
            if self.resend[msg_id].due(now_s):
                v.send_command(req.spec)
        if not self.pending:
            return DONE
        if now_s - self.started_s > self.timeout_s:
            missing = ", ".join(
                f"{r.name} (asked {r.rate_hz:g} Hz, measured {self.measured.get(m) or 0.0:.1f} Hz, "
                f"{self.resend[m].sent} requests)"
                for m, r in self.pending.items()
            )
            ack = v.acks.get(self.requests[0].spec.command)
            last = (
                f"; last SET_MESSAGE_INTERVAL result {MAV_RESULT_NAMES.get(ack.result, ack.result)}"
                if ack is not None
                else "; never acknowledged"
            )
            raise VehicleCommandError(
                f"vehicle {v.vehicle_id}: streams not arriving after {self.timeout_s:g} s: {missing}{last}",
                command=self.requests[0].spec.command,
                result=None if ack is None else ack.result,
                status_text=v.last_status_text(self.started_s),
            )
        return RUNNING


class ParamStep(Step):
    """Set a parameter: PARAM_SET resent until a PARAM_VALUE reads the value back.

    ``wire_value`` and ``param_type`` are as the autopilot wants them on the wire (PX4
    carries integers bytewise in the float field); ``decode(wire, type)`` turns what is
    read back into the value compared with ``value`` (float32 precision).
    """

    def __init__(
        self,
        name: str,
        value: float,
        wire_value: float,
        param_type: int,
        decode: Callable[[float, int], float],
        timeout_s: float,
    ) -> None:
        self.name = name
        self.value = value
        self.wire_value = wire_value
        self.param_type = param_type
        self.decode = decode
        self.timeout_s = timeout_s
        self.describe = f"set {name} = {value:g}"

    def begin(self, now_s: float) -> None:
        super().begin(now_s)
        self.resend = _Resender(now_s)

    def read_back(self, v: VehicleSession) -> float | None:
        if self.name not in v.params:
            return None
        return self.decode(v.params[self.name], v.param_types.get(self.name, self.param_type))

    def update(self, v: VehicleSession, now_s: float) -> str:
        got = self.read_back(v)
        if self.resend.sent and got is not None and math.isclose(got, self.value, rel_tol=1e-6, abs_tol=1e-6):
            return DONE
        if now_s - self.started_s > self.timeout_s:
            seen = "never read back" if got is None else f"read back {got:g}"
            raise VehicleCommandError(
                f"vehicle {v.vehicle_id}: parameter {self.name} not set to {self.value:g} after "
                f"{self.timeout_s:g} s ({self.resend.sent} tries, {seen})",
                status_text=v.last_status_text(self.started_s),
            )
        if self.resend.due(now_s):
            v.params.pop(self.name, None)  # only an answer to this PARAM_SET verifies it
            v.set_param(self.name, self.wire_value, self.param_type)
        return RUNNING
