"""PIL and stream session runners on top of :class:`~hil.link.LinkSession`.

The runners are generic: a *plant* supplies each step's inputs from the
previous outputs, and an optional *reference* computes what the target should
answer, so that every output is compared bit for bit.  The EPS composition
(rack simulator as plant, the Python reference of the composed control step
as reference) plugs in here once the composed firmware lands; the tests use
the C test target and its Python model.

A target reset or watchdog drop mid-session is resynchronised: re-handshake,
re-enter the mode, reset the reference, mark the gap in the recording.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, Sequence

from .link import LinkError, LinkNack, LinkSession, TargetReset
from .protocol import Mode, MsgType, PilStep, Result
from .recording import Recording


class Plant(Protocol):
    def inputs(self, step: int) -> Sequence[int]: ...

    def update(self, step: int, outputs: Sequence[int]) -> None: ...


class Reference(Protocol):
    def step(self, step: int, inputs: Sequence[int]) -> Sequence[int]: ...


@dataclass
class RampPlant:
    """Default plant when none is given: a deterministic ramp on every input."""

    n_inputs: int

    def inputs(self, step: int) -> list[int]:
        return [(step * (i + 1)) & 0x7FFF for i in range(self.n_inputs)]

    def update(self, step: int, outputs: Sequence[int]) -> None:
        pass


@dataclass
class SessionResult:
    mode: str
    steps: int = 0
    mismatches: int = 0
    first_mismatch: dict[str, Any] | None = None
    resyncs: int = 0
    telemetry: int = 0
    seconds: float = 0.0
    link: dict[str, int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d = {"mode": self.mode, "steps": self.steps, "mismatches": self.mismatches,
             "resyncs": self.resyncs, "telemetry": self.telemetry,
             "seconds": round(self.seconds, 3), **self.link}
        if self.first_mismatch is not None:
            d["first_mismatch"] = self.first_mismatch
        return d


def _enter(s: LinkSession, mode: Mode, watchdog_ms: int) -> None:
    s.handshake(attempts=5)
    s.set_watchdog(watchdog_ms)
    s.set_mode(mode)


def resync_pil(s: LinkSession, exc: Exception, res: Any, max_resyncs: int, watchdog_ms: int) -> None:
    """Recover a PIL run from a target reset or a WRONG_MODE NACK: re-handshake and re-enter PIL.

    Anything else, or more than ``max_resyncs`` recoveries (counted in ``res.resyncs``), re-raises."""
    if isinstance(exc, LinkNack) and exc.code != Result.WRONG_MODE:
        raise exc
    if res.resyncs >= max_resyncs:
        raise exc
    res.resyncs += 1
    _enter(s, Mode.PIL, watchdog_ms)


def run_pil(s: LinkSession, steps: int, plant: Plant,
            reference_factory: Callable[[], Reference] | None = None,
            recording: Recording | None = None, watchdog_ms: int | None = None,
            max_resyncs: int = 5) -> SessionResult:
    """Lockstep PIL: one PIL_STEP per step; compare with the reference if given."""
    # above the step budget: a step being re-sent must not trip the target's watchdog
    wd = watchdog_ms or max(500, int(2000 * s.step_budget))
    res = SessionResult("pil")
    ref = reference_factory() if reference_factory else None
    _enter(s, Mode.PIL, wd)
    t0 = time.monotonic()
    k = 0
    while k < steps:
        ins = list(plant.inputs(k))
        try:
            out = s.pil_step(k, ins).values
        except (TargetReset, LinkNack) as exc:
            resync_pil(s, exc, res, max_resyncs, wd)
            ref = reference_factory() if reference_factory else None
            if recording is not None:
                recording.mark_gap("reset" if isinstance(exc, TargetReset) else "watchdog", step=k)
            continue
        if ref is not None:
            want = tuple(ref.step(k, ins))
            if tuple(out) != want:
                res.mismatches += 1
                if res.first_mismatch is None:
                    res.first_mismatch = {"step": k, "inputs": ins, "target": list(out),
                                          "reference": list(want)}
        plant.update(k, out)
        if recording is not None:
            recording.row([k, *ins, *out])
        k += 1
    res.steps = k
    res.seconds = time.monotonic() - t0
    try:
        s.set_mode(Mode.IDLE)
    except LinkError:
        pass
    res.link = s.summary()
    return res


def run_stream(s: LinkSession, seconds: float, setpoint: Callable[[float], Sequence[int]],
               recording: Recording | None = None, watchdog_ms: int = 200,
               setpoint_period: float = 0.0025,
               on_telemetry: Callable[[float, PilStep], None] | None = None,
               columns: Sequence[str] | None = None) -> SessionResult:
    """Stream mode: the target runs its own loop; send setpoints, record telemetry.

    ``on_telemetry(t, frame)`` sees every telemetry frame; ``columns`` names its
    values in the recording (else v0, v1, ...)."""
    res = SessionResult("stream")
    _enter(s, Mode.STREAM, watchdog_ms)
    t0 = time.monotonic()
    nxt = t0
    while (now := time.monotonic()) - t0 < seconds:
        if now >= nxt:
            s.setpoint(list(setpoint(now - t0)))
            nxt += setpoint_period
        try:
            m = s.poll(max(0.0, min(0.05, nxt - time.monotonic())))
        except TargetReset:
            res.resyncs += 1
            _enter(s, Mode.STREAM, watchdog_ms)
            if recording is not None:
                recording.mark_gap("reset", t=now - t0)
            continue
        if m is None:
            continue
        if m.type == MsgType.TELEMETRY:
            t = PilStep.unpack(m.payload)
            res.telemetry += 1
            now = time.monotonic() - t0
            if on_telemetry is not None:
                on_telemetry(now, t)
            if recording is not None:
                if not recording.has_columns:
                    names = list(columns or [])
                    names += [f"v{i}" for i in range(len(names), len(t.values))]
                    recording.set_columns([("tick", ""), ("t", "s")] + [(n, "raw") for n in names])
                recording.row([t.step, round(now, 6), *t.values[:len(t.values)]])
        elif m.type == MsgType.STATUS_EVENT:
            res.resyncs += 1  # watchdog tripped: re-enter the mode
            _enter(s, Mode.STREAM, watchdog_ms)
            if recording is not None:
                recording.mark_gap("watchdog", t=now - t0)
    res.seconds = time.monotonic() - t0
    try:
        s.set_mode(Mode.IDLE)
    except LinkError:
        pass
    res.link = s.summary()
    return res
