"""Commands the ground station sends during each fault, and proof none ran twice.

``Ledger`` counts, per agent and command id, how often the agent's ``handle_command``
really ran (wrapped before ``Agent.run`` hands it to the gossip node), and how many
queries the ground station sent per id (``GroundStation.send`` asks twice when the first
gets no answer, with the same id): the drone's answer cache must turn a repeat into the
first answer, never into a second run.
"""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import Awaitable, Callable

from swarmctl.agent.phases import Phase
from swarmctl.agent.runtime import Agent
from swarmctl.gcs.station import CommandFailed, GroundStation
from swarmctl.gossip.messages import Ack, Action, Command, Role, in_network
from swarmctl.gossip.node import GossipNode, NoAnswer

NO_ANSWER = "ground station: no answer"
SEQUENCE_TIMEOUT_S = 90.0


class Ledger:
    def __init__(self) -> None:
        self.runs: Counter[tuple[int, str]] = Counter()  # (agent, command id) -> handler runs
        self.queries: Counter[str] = Counter()  # command id -> queries the station sent
        self.unanswered: Counter[str] = Counter()  # command id -> queries without an answer

    def wrap_agent(self, agent: Agent) -> None:
        """Count every run of the agent's command handler (LocalFleet's ``prepare``)."""
        inner = agent.handle_command

        async def counted(cmd: Command) -> Ack:
            self.runs[(agent.node_id, cmd.id)] += 1
            return await inner(cmd)

        agent.handle_command = counted  # type: ignore[method-assign]

    def wrap_node(self, node: GossipNode) -> None:
        """Count the ground station's queries (a retry is a second query, same id)."""
        inner = node.command

        async def command(cmd: Command, timeout_s: float | None = None) -> Ack:
            self.queries[cmd.id] += 1
            try:
                return await inner(cmd, timeout_s)
            except NoAnswer:
                self.unanswered[cmd.id] += 1
                raise

        node.command = command  # type: ignore[method-assign]

    def figures(self, ids: set[str] | None = None) -> dict[str, object]:
        """Among ``ids`` (default: all): commands, retried ones, runs, and the worst."""
        runs = {k: n for k, n in self.runs.items() if ids is None or k[1] in ids}
        queried = {i: n for i, n in self.queries.items() if ids is None or i in ids}
        twice = sorted(f"{node}:{cid}" for (node, cid), n in runs.items() if n > 1)
        return {
            "commands": len(queried),
            "queries": sum(queried.values()),
            "retried": sum(n > 1 for n in queried.values()),
            "handler_runs": sum(runs.values()),
            "max_runs_per_agent_and_id": max(runs.values(), default=0),
            "applied_twice": twice,
        }


def outcome(ack: Ack) -> str:
    if ack.ok:
        return "ok"
    return "timed out" if ack.reason.startswith(NO_ANSWER) else "refused"


class Operator:
    """The operator's commands in a fault: relocate the main network, hold and resume one
    drone, then resume --all (a no-op for a flying drone: a round trip to every drone)."""

    def __init__(self, station: GroundStation, ledger: Ledger, started: float) -> None:
        self.station, self.ledger, self.started = station, ledger, started
        self.log: list[dict[str, object]] = []

    def _note(self, op: str, target: int | None, ack: Ack | None, why: str = "") -> None:
        entry = {
            "t": round(time.monotonic() - self.started, 2),
            "op": op,
            "target": target,
            "outcome": outcome(ack) if ack is not None else "refused",
            "reason": ack.reason if ack is not None else f"ground station: {why}",
            "id": ack.command_id if ack is not None else None,
        }
        self.log.append(entry)

    def main_channel(self) -> tuple[int, int, tuple[float, float]] | None:
        """(channel, root, root's centre) of the network with the most members heard."""
        states = self.station.states()
        sizes = Counter(s.channel for s in states if in_network(s))
        for channel, _ in sizes.most_common():
            roots = [s for s in states if s.channel == channel and s.role is Role.ROOT]
            if roots:
                return channel, roots[0].id, roots[0].centre
        return None

    async def during(self, hold_target: int | None, shift_m: float, hold_s: float) -> None:
        """The sequence of one fault (each step noted, whatever it answers)."""
        await asyncio.wait_for(self._sequence(hold_target, shift_m, hold_s), SEQUENCE_TIMEOUT_S)

    async def _sequence(self, hold_target: int | None, shift_m: float, hold_s: float) -> None:
        main = self.main_channel()
        if main is None:
            self._note("relocate", None, None, "no network with a root heard")
        else:
            channel, _, (cx, cy) = main
            point = (round(cx + shift_m, 1), round(cy, 1))
            await self._op(f"relocate ch {channel}", None,
                           lambda: self.station.relocate(channel, point))  # fmt: skip
        if hold_target is not None:
            await self._send("hold", hold_target, Action.HOLD)
            await asyncio.sleep(hold_s)
            await self._send("resume", hold_target, Action.RESUME)
        await self._op("resume --all", None, lambda: self.station.broadcast(Action.RESUME, None))

    async def _send(self, op: str, target: int, action: Action) -> None:
        self._note(op, target, await self.station.send(target, action))

    async def _op(self, op: str, target: int | None, run: Callable[[], Awaitable]) -> None:
        try:
            out = await run()
        except CommandFailed as err:
            self._note(op, target, None, str(err))
            return
        for node, ack in sorted(out.acks.items()):
            self._note(op, node, ack)

    async def make_fly(self, agent: Agent, timeout_s: float) -> bool:
        """A drone this fault's commands left holding is resumed (noted as cleanup)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while agent.phase is Phase.HOLDING and loop.time() < deadline:
            await self._send("resume (cleanup)", agent.node_id, Action.RESUME)
            await asyncio.sleep(1.0)
        return agent.phase is not Phase.HOLDING


def tally(log: list[dict[str, object]]) -> dict[str, int]:
    return dict(Counter(str(e["outcome"]) for e in log))
