"""The recorder fault: a real ``swarmctl gcs record --append`` SIGKILLed and restarted,
checked against a reference recorder that never stopped.

The restarted recording must hold one header, parse line by line (a torn line only if
the kill tore one), and contain every message the reference holds outside the window it
was down: [the kill, the first line the restarted recorder wrote] (a margin either side
for the two recorders hearing the same sample some milliseconds apart), the same margin
before the reference closed, and the router's outage (only the reference, in the ground
station's process, hears that process's own command logs then).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from swarmctl.gossip.messages import (
    Ack,
    Command,
    ControlTrace,
    Detection,
    Message,
    NodeState,
    RootBeacon,
    to_json,
)
from swarmctl.recording.format import read_recording

READY = "recording to"
EDGE_S = 1.0  # margin at each edge of the window a recorder was not running


class RecorderProcess:
    """``swarmctl gcs ... record --out FILE --append`` as an operator runs it."""

    def __init__(self, repo: Path, config: Path, key_file: str, count: int, endpoint: str,
                 out: Path, log: Path) -> None:  # fmt: skip
        self.repo, self.out, self.log_path = repo, out, log
        self.command = [
            sys.executable, "-m", "swarmctl.cli", "gcs", "--config", str(config),
            "--set", f"fleet.key_file={key_file}", "--set", f"fleet.size={count}",
            "--connect", endpoint, "record", "--out", str(out), "--append",
        ]  # fmt: skip
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts: list[float] = []  # wall time each start said it was recording

    async def start(self, timeout_s: float = 60.0) -> float:
        """Start it and wait for its "recording to" (it is subscribed by then)."""
        env = {**os.environ, "PYTHONPATH": str(self.repo)}
        with self.log_path.open("ab") as log:
            mark = log.tell()
            self.proc = subprocess.Popen(self.command, stdout=subprocess.DEVNULL, stderr=log,
                                         env=env, cwd=self.repo)  # fmt: skip
        deadline = time.monotonic() + timeout_s
        while READY not in self.log_path.read_bytes()[mark:].decode(errors="replace"):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                tail = self.log_path.read_bytes()[mark:].decode(errors="replace")[-600:]
                raise RuntimeError(f"gcs record did not start (rc {self.proc.poll()}): {tail}")
            await asyncio.sleep(0.1)
        self.starts.append(time.time())
        return self.starts[-1]

    def kill(self) -> float:
        """SIGKILL, as a crash: returns the wall time of the kill."""
        assert self.proc is not None
        killed = time.time()
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)
        return killed

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """Ctrl-C (it closes its file), a kill if it does not end in ``timeout_s``."""
        if self.proc is None or self.proc.poll() is not None:
            return None if self.proc is None else self.proc.returncode
        self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
            return None


def key(msg: Message) -> tuple[object, ...]:
    """What identifies one message in two recordings of the same flight."""
    if isinstance(msg, NodeState):
        return ("state", msg.id, msg.seq)
    if isinstance(msg, RootBeacon):
        return ("beacon", msg.root, msg.seq)
    if isinstance(msg, ControlTrace):
        return ("trace", msg.node, msg.t)
    if isinstance(msg, Detection):
        return ("detect", msg.node, msg.t)
    if isinstance(msg, Command):
        return ("cmd", msg.id)
    if isinstance(msg, Ack):
        return ("ack", msg.command_id, msg.node)
    return ("other", to_json(msg))


def compare(restarted: Path, reference: Path, killed: float, reference_end: float,
            outages: list[tuple[float, float]]) -> dict:  # fmt: skip
    """The restarted recording against the reference (see the module docstring).
    ``outages``: wall-time spans the router was down, when only the reference (in the
    ground station's process) heard what that process published itself: not checked."""
    got, ref = read_recording(restarted), read_recording(reference)
    times = [t for t, _ in got.lines]
    before = [t for t in times if t <= killed]
    after = [t for t in times if t > killed]
    if not before or not after:
        return {"error": f"no line before ({len(before)}) or after ({len(after)}) the kill"}
    first, last_before, first_after = min(times), max(before), min(after)
    have = {key(m) for _, m in got.lines}
    checked = missing = in_gap = 0
    examples: list[str] = []
    for t, m in ref.lines:
        if last_before < t < first_after:
            in_gap += 1
        covered = (first + EDGE_S < t < killed - EDGE_S
                   or first_after + EDGE_S < t < reference_end - EDGE_S)  # fmt: skip
        if not covered or any(a - EDGE_S <= t <= b + EDGE_S for a, b in outages):
            continue
        checked += 1
        if key(m) not in have:
            missing += 1
            if len(examples) < 5:
                examples.append(f"{t:.2f} {key(m)}")
    headers = restarted.read_text().count('"kind":"header"')
    return {
        "lines": len(got.lines),
        "torn_or_bad_lines": got.skipped,
        "headers": headers,
        "resume_lines": len(got.resumed),
        "gap_s": first_after - last_before,  # last line before the kill -> first after
        "down_s": first_after - killed,  # the kill -> first line of the restarted one
        "reference_lines": len(ref.lines),
        "reference_in_gap": in_gap,
        "checked": checked,
        "missing": missing,
        "missing_examples": examples,
        "reference_torn": ref.skipped,
    }
