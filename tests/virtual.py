"""The daemon and the simulated autopilot in virtual time, much faster than real time.

Both are the production classes, driven through their stepping interface: a
``FlightDaemon`` (``tick`` and ``tick_done``: its observation, the link's parser, the output
profile, the commands of its control socket, the flight log) and a ``SimulatedAutopilot``
(``step`` and ``service``: its protocol, its ArduCopter rules and its airframe), each on the
same virtual clock, joined by an in-memory datagram link that carries real MAVLink bytes. What
the harness itself does:

* the clock, and an asyncio event loop on it (``VirtualLoop``): a command's timeouts, the
  link's heartbeat and a disarm's retries run in virtual seconds;
* the daemon's schedule, from ``FixedRateLoop.next_deadline`` (absolute deadlines, the
  telemetry's phase, overrun periods skipped, never a burst), with ``stalls`` (stretches in which the daemon does not run: a
  stopped process; what the autopilot sends meanwhile waits in the link) and ``slow_ticks``
  (ticks that take long, their commands out when they end: a starved process);
* the autopilot's side as the rig drives it: its physics steps, and its fault parameters
  (``SIM_TELEM_OFF``, ``SIM_HB_OFF``) over the spans in ``telemetry_off``/``heartbeat_off``.

What this leaves to the real-time tests: sockets and their timing, processes and signals,
``FixedRateLoop`` itself (tests/test_loop.py, tests/test_paused_time.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import selectors
import shutil
import tempfile
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from quadctl.config import load_config
from quadctl.core.allocation import Mixer
from quadctl.daemon import FlightDaemon
from quadctl.daemon.flight import Flight, State, tilt_rad
from quadctl.mavlink.transport import Transport
from quadctl.recorder import FlightLog, read_log
from quadctl.settings import Config
from quadctl.sim.autopilot_rules import Disarm
from quadctl.sim.options import PeerOptions
from quadctl.sim.peer import SimulatedAutopilot
from quadctl.sim.plant import Plant
from tests.conftest import AUTOPILOT_PARAMS, DEFAULT_CONFIG

T0_S = 100.0  # the virtual monotonic clock at the start (the daemon's t0 is never zero)
EKF_SETTLE_S = 0.5  # as the rig starts its sim


class VirtualClock:
    def __init__(self, t_s: float) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


class _NoWaitSelector(selectors.DefaultSelector):
    def select(self, timeout: float | None = None) -> list[Any]:
        return super().select(0)  # time passes only when the harness moves the clock


class VirtualLoop(asyncio.SelectorEventLoop):
    """An event loop whose time is the virtual clock: a timer fires once the harness has
    moved the clock past it; the selector never waits (threads, e.g. the log's, still wake it)."""

    def __init__(self, clock: VirtualClock) -> None:
        super().__init__(_NoWaitSelector())
        self._virtual = clock

    def time(self) -> float:
        return self._virtual()


class MemoryTransport(Transport):
    """One end of an in-memory datagram link: what the other end writes arrives here at the
    virtual time it was written (plus ``send_delay_s`` of the writer: a tick still running),
    and is taken in by ``poll``, as the daemon's UDP transport takes its datagrams at a tick."""

    datagrams = True

    def __init__(self, clock: VirtualClock) -> None:
        self.clock = clock
        self.inbox: deque[tuple[float, bytes]] = deque()
        self.peer: MemoryTransport | None = None
        self.on_bytes: Callable[[bytes], None] | None = None
        self.send_delay_s = 0.0

    @staticmethod
    def pair(clock: VirtualClock) -> tuple[MemoryTransport, MemoryTransport]:
        a, b = MemoryTransport(clock), MemoryTransport(clock)
        a.peer, b.peer = b, a
        return a, b

    async def open(self, on_bytes: Callable[[bytes], None]) -> None:
        self.on_bytes = on_bytes

    def write(self, data: bytes) -> None:
        assert self.peer is not None
        self.peer.inbox.append((self.clock() + self.send_delay_s, bytes(data)))

    def poll(self) -> None:
        now = self.clock()
        while self.inbox and self.inbox[0][0] <= now and self.on_bytes is not None:
            self.arrival_s, data = self.inbox.popleft()
            self.on_bytes(data)
        self.arrival_s = None

    @property
    def connected(self) -> bool:
        return True

    def close(self) -> None:
        self.on_bytes = None


class _Daemon(FlightDaemon):
    """The daemon as it runs, with every event kept (it keeps its last 200 only)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.all_events: list[dict[str, Any]] = []
        super().__init__(*args, **kwargs)

    def event(self, kind: str, **fields: Any) -> None:
        super().event(kind, **fields)
        self.all_events.append(self.events[-1])


@dataclass
class Tick:
    t_s: float  # since T0_S
    state: State
    pos_m: tuple[float, float, float]  # the plant's truth
    tilt_rad: float
    seen_tilt_rad: float | None  # in the fresh telemetry the tick used (None: not fresh)
    pwm_us: tuple[float, ...]  # what the tick sent
    controlled: bool  # the controller flew this tick
    telemetry_age_s: float  # of the older of the two samples in use at the tick's start


_open: list[VirtualFlight] = []  # closed by close_all (tests/test_flight_virtual.py's fixture)


@dataclass
class VirtualFlight:
    config: Config = field(default_factory=lambda: load_config(DEFAULT_CONFIG))
    gust: bool = False
    esc_outputs: tuple[int, ...] = (1, 2, 3, 4)  # the sim's servo outputs wired to the ESCs
    param_file: Path = AUTOPILOT_PARAMS  # loaded onto the sim's ArduCopter defaults
    # the sim's EKF noise: position m (velocity twice that, m/s), angles rad, rates rad/s
    noise: tuple[float, float, float] = (0.0, 0.0, 0.0)
    seed: int = 0
    # (from, to) seconds since T0_S: the daemon does not run (its ticks wait)
    stalls: list[tuple[float, float]] = field(default_factory=list)
    # (from, to): the autopilot sends no ATTITUDE / LOCAL_POSITION_NED (SIM_TELEM_OFF) / no
    # heartbeat (SIM_HB_OFF)
    telemetry_off: list[tuple[float, float]] = field(default_factory=list)
    heartbeat_off: list[tuple[float, float]] = field(default_factory=list)
    # (from, to, s): each tick in the span takes this long (a process that gets a fraction
    # of a CPU); its command leaves when it ends, and it may overrun
    slow_ticks: list[tuple[float, float, float]] = field(default_factory=list)
    # where in the sim's 4 ms stream slots the daemon's first deadline falls: it starts at
    # any moment of the autopilot's stream, not on its grid
    start_phase_s: float = 0.0017

    def __post_init__(self) -> None:
        self.clock = VirtualClock(T0_S)
        self.loop = VirtualLoop(self.clock)
        self.tmp = Path(tempfile.mkdtemp(prefix="quadctl-virtual-"))
        options = PeerOptions(
            endpoints=[], ekf_settle_s=EKF_SETTLE_S, paper_gust=self.gust, seed=self.seed,
            param_file=self.param_file, esc_outputs=self.esc_outputs,
            noise_pos_m=self.noise[0], noise_att_rad=self.noise[1], noise_rate_rad_s=self.noise[2],
        )  # fmt: skip
        self.sim = SimulatedAutopilot(self.config, options, clock=self.clock)
        self.daemon = _Daemon(
            self.config, socket_path=str(self.tmp / "control.sock"), socket_group=None,
            log_dir=str(self.tmp / "logs"), clock=self.clock,
        )  # fmt: skip
        self.link_daemon, self.link_sim = MemoryTransport.pair(self.clock)
        self.daemon.link.transport = self.link_daemon
        self.loop.run_until_complete(self._connect())
        self.period_s = self.daemon.period_s
        self.sim_step_s = 1.0 / self.config.sim.rate_hz
        self.ticks: list[Tick] = []
        self.deadline_s = T0_S + self.period_s + self.start_phase_s
        self.overruns = 0
        _open.append(self)

    async def _connect(self) -> None:
        await self.sim.attach(self.link_sim)
        await self.daemon.link.start()

    def close(self) -> None:
        """Close the flight's log and wait (in real time) for its writer to finish the file;
        whatever else the daemon still had running is cancelled."""
        with contextlib.suppress(Exception):
            self.loop.run_until_complete(self._finish())
        self.loop.close()
        shutil.rmtree(self.tmp, ignore_errors=True)

    def finished_log(self) -> FlightLog:
        """The newest flight's log, finished (its writer waited for) and read back with the
        stock reader: the flight ends here, as a daemon's does at its exit."""
        self.loop.run_until_complete(self._finish())
        return read_log(sorted((self.tmp / "logs").glob("*.mcap"))[-1])

    async def _finish(self) -> None:
        d = self.daemon
        for task in d.background_tasks:
            task.cancel()
        d.close_log()  # its writer's finish is a task of its own
        deadline = time.monotonic() + 30.0
        while d.background_tasks and time.monotonic() < deadline:
            await asyncio.sleep(0)
            time.sleep(0.002)  # the writer, in a thread, in real time
        await d.link.close()

    # ---- what the parts are ----------------------------------------------------------

    @property
    def now(self) -> float:
        return self.clock()

    @property
    def flight(self) -> Flight:
        return self.daemon.flight

    @property
    def plant(self) -> Plant:
        return self.sim.plant

    @property
    def mixer(self) -> Mixer:
        return self.daemon.mixer

    @property
    def events(self) -> list[dict[str, Any]]:
        return self.daemon.all_events

    @property
    def autopilot_armed(self) -> bool:
        return self.sim.armed

    # ---- time ------------------------------------------------------------------------

    @staticmethod
    def _inside(t: float, spans: list[tuple[float, float]]) -> bool:
        return any(a <= t < b for a, b in spans)

    def _advance_to(self, t_abs: float) -> None:
        """The autopilot flies to ``t_abs``: its physics steps, each followed by what it
        reads and sends. The daemon does nothing meanwhile (its other tasks run between
        its ticks, in ``_in_loop``, as they do between ``FixedRateLoop``'s)."""
        sim = self.sim
        while self.now + 0.5 * self.sim_step_s < t_abs:
            self.clock.t_s += self.sim_step_s
            t = self.now - T0_S
            sim.params["SIM_TELEM_OFF"] = float(self._inside(t, self.telemetry_off))
            sim.params["SIM_HB_OFF"] = float(self._inside(t, self.heartbeat_off))
            self.link_sim.poll()
            sim.step(self.sim_step_s)
            sim.service(self.now)

    def _tick(self, lateness_s: float) -> None:
        d = self.daemon
        now = self.now
        t_s = now - T0_S
        cost = sum(c for a, b, c in self.slow_ticks if a <= t_s < b)
        self.link_daemon.send_delay_s = cost  # what the tick sends leaves when it ends
        self.link_daemon.poll()  # the tick's own poll would: what has arrived by its start
        att, pos = d.link.attitude, d.link.position
        age_s = now - min(att.received_s, pos.received_s) if att and pos else math.inf
        self.loop.run_until_complete(self._in_loop(now, lateness_s))
        self.link_daemon.send_delay_s = 0.0
        obs = d.last_observation
        assert obs is not None
        truth = self.plant.measure()
        seen = tilt_rad(obs.state) if obs.fresh and obs.state is not None else None
        self.ticks.append(Tick(t_s, d.flight.state, truth.pos_m, tilt_rad(truth), seen,
                               d.last_pwm_sent, d.last_decision is not None and d.last_decision.out is not None,
                               age_s))  # fmt: skip
        if cost > 0:
            self._advance_to(now + cost)

    async def _in_loop(self, now: float, lateness_s: float) -> None:
        """A tick inside the event loop, as ``FixedRateLoop`` runs it, then the daemon's other
        work until the next one (commands, the link's heartbeat, a disarm's retries): what
        is ready now, and what that makes ready in turn."""
        self.daemon.tick(now, lateness_s)
        self.daemon.tick_done(now)
        for _ in range(100):
            await asyncio.sleep(0)
            if not self.loop._ready:  # type: ignore[attr-defined]
                break

    def run(self, duration_s: float) -> None:
        self.run_until(lambda: False, duration_s, must=False)

    def run_until(self, done: Callable[[], bool], timeout_s: float, must: bool = True) -> float:
        """Tick until ``done()``; returns the virtual seconds it took."""
        start = self.now
        while not done():
            if self.now - start > timeout_s:
                assert not must, (
                    f"not done after {timeout_s} s: {self.flight.state} {self.events[-3:]}"
                )
                break
            t = self.deadline_s
            for a, b in self.stalls:  # the daemon runs again at the end of a stall
                if a <= t - T0_S < b:
                    t = T0_S + b
            self._advance_to(t)
            self._tick(self.now - self.deadline_s)
            self.deadline_s, overran = self.daemon.loop.next_deadline(self.deadline_s, self.now)
            self.overruns += overran
        return self.now - start

    # ---- what an operator does: the control socket's commands ------------------------

    def request(self, cmd: str, timeout_s: float = 20.0, **args: Any) -> dict[str, Any]:
        """A command as the control socket hands it to the daemon; ticks until answered."""
        task = self.loop.create_task(self.daemon.handle_request({"cmd": cmd, **args}))
        self.run_until(task.done, timeout_s)
        return task.result()

    def ok(self, cmd: str, **args: Any) -> dict[str, Any]:
        reply = self.request(cmd, **args)
        assert reply.get("ok"), f"{cmd}: {reply}"
        return reply

    def wait_armable(self) -> None:
        """Until the daemon is ready and the sim's pre-arm checks pass (its EKF settled)."""
        self.run_until(lambda: self.flight.state == State.READY, 5.0)
        self.run_until(lambda: self.now - T0_S > EKF_SETTLE_S, 5.0)

    def arm(self) -> None:
        self.wait_armable()
        self.ok("arm")

    def take_off(self, alt_m: float = 1.0) -> None:
        self.ok("takeoff", alt_m=alt_m)

    def fly_to_hold(self, alt_m: float = 1.0) -> None:
        self.arm()
        self.run(0.5)
        self.take_off(alt_m)
        self.run_until(lambda: self.flight.state == State.HOLD, 10.0)

    def track(self, trajectory: dict[str, Any]) -> float:
        """Upload ``trajectory`` (a trajectory file's ``trajectory`` mapping) and start it;
        returns the transfer's duration (s) before it."""
        self.ok("upload", trajectory={"trajectory": trajectory}, source="virtual")
        return float(self.ok("start")["transfer_s"])

    def land(self) -> None:
        self.ok("land")

    # ---- what the autopilot does on its own ------------------------------------------

    def autopilot_disarms(self, statustext: str | None = None) -> None:
        """The autopilot disarms in flight: unexplained (a pilot's switch, another ground
        station), or with the STATUSTEXT of one of its failsafes."""
        if statustext is None:
            self.sim.disarm_now()
        else:
            self.sim.disarm(Disarm(statustext, "failsafe"))

    # ---- what happened ---------------------------------------------------------------

    def failsafes(self) -> list[tuple[str, str]]:
        return [(e["reason"], e["action"]) for e in self.events if e["kind"] == "failsafe"]

    def transitions(self) -> list[tuple[str, str]]:
        return [(e["from"], e["to"]) for e in self.events if e["kind"] == "transition"]

    def max_tilt_deg(self, from_s: float = 0.0) -> float:
        return math.degrees(max(t.tilt_rad for t in self.ticks if t.t_s >= from_s))

    def on_ground_disarmed(self) -> bool:
        return (
            self.flight.state in (State.DISARMED, State.READY, State.CONNECTED)
            and not self.sim.armed
            and self.plant.on_ground
        )


def close_all() -> None:
    while _open:
        _open.pop().close()
