"""``multical gateway plc-test``: the bridge's side of the PLC contract, played clause by clause
against a PLC program before commissioning (docs/integration-opcua.md, "Testing a PLC program").

Over the bridge's own session (:class:`~multical.gateway.plc.PlcLink`, the config's security,
user and node map) each clause drives the nodes the bridge writes and waits (on the
subscription) for what the PLC must answer; a clause that does not hold fails with what was
seen and the rule to fix. The robot moves: ``target_joints_deg`` must be a safe pose. The
time the PLC took to take each request up is reported against ``timing.handshake_timeout_s``.

How long the robot may take to leave production once ``JobActive`` or ``StopFlag`` asks it
to (the intermission each handshake clause waits for, the stop flag and job active clauses)
is ``leave_production_s``: by default ``timing.move_timeout_s`` (a real robot may finish its
cycle first); a test against the simulator, whose robot leaves production in its next scan,
gives a shorter one, so a program that never leaves production fails or skips in seconds.
That wait is made once: after it, each clause that needs an intermission skips at once,
saying so ("not tried: ..."), so a program ignoring ``JobActive`` is reported after one wait,
not one per clause.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from multical.gateway.plc import PlcLink


@dataclass
class Clause:
    """One clause: ``name``, the rule, whether it held, what was seen when not, the fix."""

    name: str
    rule: str
    fix: str
    ok: bool = False
    seen: str = ""
    skipped: str = ""  # why the clause could not be checked (it does not fail the test)

    def line(self) -> str:
        if self.skipped:
            return f"SKIP  {self.name}: {self.rule}\n      not checked: {self.skipped}"
        head = f"{'PASS' if self.ok else 'FAIL'}  {self.name}: {self.rule}"
        return head if self.ok else f"{head}\n      seen: {self.seen}\n      fix: {self.fix}"


@dataclass
class Report:
    clauses: list[Clause] = field(default_factory=list)
    take_up_s: list[float] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.clauses)

    def lines(self, handshake_timeout_s: float) -> list[str]:
        out = [c.line() for c in self.clauses]
        if self.take_up_s:
            worst = max(self.take_up_s)
            out.append(
                f"scan margin: requests taken up within {worst * 1000:.0f} ms (worst of "
                f"{len(self.take_up_s)}); timing.handshake_timeout_s = "
                f"{handshake_timeout_s:g} s"
            )
        n_ok = sum(c.ok for c in self.clauses)
        out.append(f"{'PASS' if self.ok else 'FAIL'}: {n_ok} of {len(self.clauses)} clauses")
        return out


class _Seen(Exception):
    pass


class _Skip(Exception):
    pass


class Conformance:
    """The clauses over a connected ``link``; ``joints_deg`` the pose moved to, ``position``
    the fixture position sent; ``leave_production_s`` (s, default ``timing.move_timeout_s``):
    how long the robot may take to leave production (see the module doc)."""

    def __init__(
        self,
        link: PlcLink,
        joints_deg: list[float],
        position: int = 1,
        leave_production_s: float | None = None,
    ) -> None:
        self.link, self.joints, self.position = link, joints_deg, position
        self.leave_production_s = (
            link.timing.move_timeout_s if leave_production_s is None else leave_production_s
        )
        self.report = Report()
        self._target = 900_000
        self._no_intermission = ""  # why the robot never reached one: later clauses skip

    # -- helpers ---------------------------------------------------------------------------
    def _v(self, name: str) -> Any:
        return self.link.values.get(name)

    async def _until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        if not await self.link.until(pred, timeout_s):
            v = self.link.values
            raise _Seen(
                f"{what} not seen within {timeout_s:g} s: AcceptedSequence = "
                f"{v.get('accepted_sequence')!r}, InPosition = {v.get('in_position')!r}, "
                f"ReachedSequence = {v.get('reached_sequence')!r}, Fault = "
                f"{v.get('move_fault')!r}, State = {v.get('robot_state')!r}"
            )

    async def _intermission(self) -> None:
        """The robot at an intermission, as the bridge has it for a job: JobActive set and
        Robot.State not producing (a request is taken up only then)."""
        link, wait_s = self.link, self.leave_production_s
        if self._no_intermission:  # waited out once: every later clause would wait as long
            raise _Skip(f"not tried: {self._no_intermission}")
        await link.write(job_active=True)
        if not await link.until(lambda: self._v("robot_state") != "producing", wait_s):
            self._no_intermission = (
                f"Robot.State stayed 'producing' for {wait_s:g} s with JobActive set: "
                "a request is taken up only at an intermission (the job active clause)"
            )
            raise _Skip(self._no_intermission)

    async def _write_request(self) -> tuple[int, int]:
        """Write a new request (target, sequence last, then Request)."""
        link = self.link
        link.sequence += 1
        self._target += 1
        seq, target = link.sequence, self._target
        await link.write(
            target_id=target,
            target_joints_deg=[float(v) for v in self.joints],
            via_joints_deg=[],
            approach_joints_deg=[],
            from_home=False,
            position=int(self.position),
            align=False,
            sequence=seq,
        )
        await link.write(request=True)
        return seq, target

    async def _offer(self) -> tuple[int, int]:
        """At an intermission, write a new request; wait until it is taken up."""
        t = self.link.timing
        await self._intermission()
        t0 = time.monotonic()
        seq, target = await self._write_request()
        await self._until(
            lambda: self._v("accepted_sequence") == seq,
            t.handshake_timeout_s,
            f"AcceptedSequence = {seq}",
        )
        self.report.take_up_s.append(time.monotonic() - t0)
        return seq, target

    async def _idle(self) -> None:
        """Withdraw and wait until the PLC holds nothing (between clauses)."""
        await self.link.write(request=False, done=False)
        await self._until(
            lambda: (
                self._v("accepted_sequence") == 0
                and not self._v("in_position")
                and not self._v("move_fault")
            ),
            self.link.timing.handshake_timeout_s,
            "AcceptedSequence = 0, InPosition false, no Fault",
        )

    async def _reached(self, seq: int, target: int) -> None:
        n = self.link.nodes
        await self._until(
            lambda: bool(self._v("in_position")) and self._v("reached_sequence") == seq,
            self.link.timing.move_timeout_s,
            f"InPosition with ReachedSequence = {seq}",
        )
        echo = (await self.link.read(n.reached_target_id))[0]
        if echo != target:
            raise _Seen(f"ReachedTargetId = {echo!r} for request {seq}, which asked {target}")

    async def _clause(
        self, name: str, rule: str, fix: str, body: Callable[[], Awaitable[None]]
    ) -> None:
        c = Clause(name, rule, fix)
        try:
            await body()
            c.ok = True
        except _Seen as exc:
            c.seen = str(exc)
        except _Skip as exc:
            c.ok, c.skipped = True, str(exc)
        self.report.clauses.append(c)
        if not c.ok:
            with contextlib.suppress(_Seen):
                await self._idle()

    # -- the clauses -----------------------------------------------------------------------
    async def run(self) -> Report:
        await self._clause(
            "withdrawal at start",
            "with Request false the PLC holds nothing (AcceptedSequence 0, InPosition false, "
            "Fault cleared)",
            "in every state, Request false: stop, InPosition := FALSE, Fault := '', "
            "AcceptedSequence := 0",
            self._idle,
        )
        await self._clause(
            "not while producing",
            "a request offered while the robot produces is not taken up (AcceptedSequence stays 0)",
            "IDLE: take a request up only in a scan where the robot does not produce; it "
            "waits for the intermission",
            self._not_while_producing,
        )
        await self._clause(
            "handshake",
            "a request is taken up (AcceptedSequence := Sequence) and answered: "
            "ReachedSequence, ReachedTargetId of that request, then InPosition",
            "IDLE: on Request with a new Sequence, AcceptedSequence := Sequence; on settling "
            "write ReachedTargetId and ReachedSequence of the request taken up, InPosition last",
            self._handshake,
        )
        await self._clause(
            "done",
            "Done clears InPosition and AcceptedSequence (Request still true)",
            "IN_POSITION: on Done, InPosition := FALSE, AcceptedSequence := 0",
            self._done,
        )
        await self._clause(
            "withdrawal acknowledged",
            "a request withdrawn mid-move is acknowledged: AcceptedSequence back to 0",
            "MOVING: on Request false, stop the move and write AcceptedSequence := 0",
            self._withdrawal,
        )
        await self._clause(
            "echo of the request taken up",
            "a TargetId written mid-move under the same Sequence does not change the answer",
            "copy the request when taking it up; echo the copy (not the inputs now) when latching",
            self._echo,
        )
        await self._clause(
            "replaced request",
            "a new Sequence mid-move ends the old request; the new one is answered",
            "MOVING: when Sequence differs from the one taken up, abort, AcceptedSequence := 0, "
            "then take the new request up",
            self._replaced,
        )
        await self._clause(
            "mount",
            "Mount.MountedSequence := Mount.Sequence once the device is mounted, only while "
            "Mount.Request is true",
            "while Mount.Request and Mount.Sequence <> MountedSequence, ask for the device at "
            "Mount.Position; on the HMI's button (or the sensor): MountedSequence := "
            "Mount.Sequence; never without Mount.Request",
            self._mount,
        )
        await self.link.write(job_active=False)  # the robot may produce again
        await self._clause(
            "stop flag",
            "the robot does not produce while Service.StopFlag is true",
            "ProductionEnable := NOT Service.StopFlag; publish Robot.State = 'idle' when stopped",
            lambda: self._holds("stop_flag", True),
        )
        await self._clause(
            "job active",
            "the robot does not produce while Service.JobActive is true",
            "hold the intermission while Service.JobActive",
            lambda: self._holds("job_active", True),
        )
        return self.report

    async def _not_while_producing(self) -> None:
        link, t = self.link, self.link.timing
        await link.write(job_active=False)
        if not await link.until(
            lambda: self._v("robot_state") == "producing", t.handshake_timeout_s
        ):
            raise _Skip(
                f"Robot.State is {self._v('robot_state')!r}, not 'producing', for "
                f"{t.handshake_timeout_s:g} s: run it again while the robot produces"
            )
        seq, _ = await self._write_request()
        taken = await link.until(
            lambda: self._v("accepted_sequence") == seq or bool(self._v("in_position")),
            t.handshake_timeout_s,
        )
        state = self._v("robot_state")
        await self._idle()
        if taken and state == "producing":
            raise _Seen(
                f"AcceptedSequence = {seq} while Robot.State = 'producing' (the request was "
                "taken up in production)"
            )

    async def _mount(self) -> None:
        link, t = self.link, self.link.timing
        n = link.nodes
        link.mount_sequence += 1
        seq = link.mount_sequence
        await link.write(
            mount_request=False,
            mount_position=int(self.position),
            mount_recalibration_id=0,
            mount_sequence=seq,
        )
        try:
            # a whole handshake: the PLC has scanned the unasked mount since
            await self._handshake()
            echo = (await link.read(n.mounted_sequence))[0]
            if echo == seq:
                raise _Seen(
                    f"MountedSequence = {seq} with Mount.Request false (a mount confirmed "
                    "that was not asked for)"
                )
            await link.write(mount_request=True)
            if not await link.until(lambda: self._v("mounted_sequence") == seq, t.move_timeout_s):
                raise _Seen(
                    f"MountedSequence = {self._v('mounted_sequence')!r}, not {seq}, "
                    f"{t.move_timeout_s:g} s after Mount.Request (press the HMI's mounted "
                    "button, or have the sensor see the device, while this clause runs)"
                )
        finally:
            await link.write(mount_request=False)

    async def _handshake(self) -> None:
        await self._idle()
        seq, target = await self._offer()
        await self._reached(seq, target)
        await self.link.write(done=True, request=False)
        await self._idle()

    async def _done(self) -> None:
        seq, target = await self._offer()
        await self._reached(seq, target)
        await self.link.write(done=True)
        await self._until(
            lambda: not self._v("in_position") and self._v("accepted_sequence") == 0,
            self.link.timing.handshake_timeout_s,
            "InPosition false and AcceptedSequence = 0 after Done",
        )
        await self._idle()

    async def _withdrawal(self) -> None:
        await self._offer()
        await self.link.write(request=False)
        await self._idle()

    async def _echo(self) -> None:
        seq, target = await self._offer()
        await self.link.write(target_id=target + 50_000)
        await self._reached(seq, target)
        await self._idle()

    async def _replaced(self) -> None:
        await self._offer()
        seq, target = await self._offer()  # Request stays true: only the Sequence changes
        await self._reached(seq, target)
        await self._idle()

    async def _holds(self, signal: str, value: Any) -> None:
        link, t = self.link, self.link.timing
        if not await link.until(
            lambda: self._v("robot_state") == "producing", t.handshake_timeout_s
        ):
            raise _Skip(
                f"Robot.State is {self._v('robot_state')!r}, not 'producing', for "
                f"{t.handshake_timeout_s:g} s: run it again while the robot produces"
            )
        try:
            await link.write(**{signal: value})
            await self._until(
                lambda: self._v("robot_state") != "producing",
                self.leave_production_s,
                f"Robot.State other than 'producing' with {signal} = {value}",
            )
        finally:
            await link.write(**{signal: not value})


async def plc_test(
    link: PlcLink,
    joints_deg: list[float],
    position: int = 1,
    leave_production_s: float | None = None,
) -> Report:
    """Connect ``link`` (its own task) and run every clause (``leave_production_s``: see
    :class:`Conformance`)."""
    stop = asyncio.Event()
    task = asyncio.create_task(link.run(stop))
    try:
        waiter = asyncio.create_task(link.connected.wait())
        done, _ = await asyncio.wait(
            {waiter, task}, timeout=link.timing.plc_lost_timeout_s, return_when="FIRST_COMPLETED"
        )
        if waiter not in done:
            waiter.cancel()
            why = link.refusal or link.last_error or "no answer"
            raise ConnectionError(f"PLC {link.plc.endpoint}: no session: {why}")
        return await Conformance(link, joints_deg, position, leave_production_s).run()
    finally:
        stop.set()
        await asyncio.gather(task, return_exceptions=True)
