"""``swarmctl demo``: the whole system from one command, on this machine.

A Zenoh router, a sitl_mock PX4 fleet, one agent per vehicle, a recorder and a ground
station flying the scripted mission (``demo.mission``); then the flight's EDR from the
recording with the simulator's detection code, against events generated for the flight.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

from swarmctl.config import Config
from swarmctl.core.events import EventModel
from swarmctl.demo.local_fleet import LocalFleet
from swarmctl.demo.mission import DemoResult, Mission, PhaseResult, fly, fly_coverage
from swarmctl.gcs.station import GroundStation
from swarmctl.gcs.station import warm_up as station_warm_up
from swarmctl.gcs.web.browser import BrowserMissing, Camera
from swarmctl.gcs.web.run import Listen, live_server
from swarmctl.recording import analyze as flight
from swarmctl.recording.format import Recorder, header_for, read_recording
from swarmctl.sim.runner import simulate


async def run_demo(
    config: Config,
    drones: int,
    dwell_s: float,
    out: Path,
    seed: int,
    say: Callable[[str], None],
    web: Listen | None = None,
) -> DemoResult:
    """The scripted mission (``fly``), or on a config flying coverage mode (from
    ``coverage_config``) the coverage-mode flight (``fly_coverage``; ``dwell_s`` is then
    its recorded window), then the EDR. ``web``: serve the map there while it flies (read
    only: the script commands the fleet) and save a picture of it (``map.png``)."""
    out.mkdir(parents=True, exist_ok=True)
    recording = out / "flight.jsonl"
    if recording.exists():
        recording.unlink()  # a demo writes its own folder afresh
    # low layers and a low RTL altitude keep the demo short; a real fleet sets its own
    config = config.with_overrides({"agent.altitude_m": 10.0, "agent.layer_step_m": 2.0})
    coverage = config.agent.formation == "coverage"
    rtl_alt = config.agent.layer_altitude(config.agent.layers - 1) + 5.0
    params = {"RTL_RETURN_ALT": rtl_alt}
    station_warm_up(config.uav.comm_range_m)  # agents warm up theirs in LocalFleet
    camera = await _camera_for(web, say)
    try:
        result = await _fly_demo(
            config, drones, dwell_s, out, recording, params, say, web, camera
        )
    finally:
        if camera is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(camera.close(), 15)
    result.drones, result.out = drones, str(out)
    try:
        result.files.update(evaluate(config, recording, out, seed, result))
    except (ValueError, OSError) as err:  # nothing recorded (stopped before any drone was heard)
        result.phases.append(PhaseResult("edr", False, str(err)))
        return result
    say(f"EDR {result.edr:.3f} (delivered {result.delivered_edr:.3f}), static events, seed {seed}")
    if coverage:
        result.sim_edr, result.sim_duration_s = simulated_edr(config, recording, seed)
        say(
            f"the simulator on the same config and seed, {result.sim_duration_s:.1f} s: "
            f"EDR {result.sim_edr:.3f}"
        )
    return result


async def _fly_demo(
    config: Config,
    drones: int,
    dwell_s: float,
    out: Path,
    recording: Path,
    params: dict[str, float],
    say: Callable[[str], None],
    web: Listen | None,
    camera: Camera | None,
) -> DemoResult:
    """The fleet up, the mission flown (recorded, the map served), the fleet down."""
    coverage = config.agent.formation == "coverage"
    async with LocalFleet(config, drones, vehicle_params=params, centred=coverage) as fleet:
        say(f"{drones} mock PX4 vehicles, {drones} agents and a Zenoh router on 127.0.0.1")
        station = GroundStation(fleet.observer, fleet.config)

        def recorder() -> Recorder:
            rec = Recorder.open_with(recording, header_for(fleet.config, None, time.time()))
            rec.attach(fleet.observer)
            return rec

        mission = Mission(station, fleet.config, say, recorder)
        async with _map_of(mission, web, out, coverage, camera) as pictures:
            try:
                if coverage:
                    await fly_coverage(mission, drones, dwell_s)
                else:
                    mission.record()
                    await fly(mission, drones, dwell_s)
            finally:
                mission.stop_recording()
    result = mission.result
    result.files.update(pictures)
    return result


async def _camera_for(web: Listen | None, say: Callable[[str], None]) -> Camera | None:
    """The map's camera, its Chromium started now: before any drone flies (its start
    takes the CPU a fleet on this machine needs for its setpoints). None: no picture."""
    if web is None:
        return None
    camera = Camera()
    try:
        await camera.start()
    except Exception as err:  # no browser here: the demo flies without the picture
        say(f"no map picture: {err if isinstance(err, BrowserMissing) else repr(err)}")
        with contextlib.suppress(Exception):
            await asyncio.wait_for(camera.close(), 15)
        return None
    return camera


@contextlib.asynccontextmanager
async def _map_of(
    mission: Mission, web: Listen | None, out: Path, coverage: bool, camera: Camera | None
) -> AsyncIterator[dict[str, str]]:
    """Serve the live map while the demo flies (``web``), and take its picture once the
    formation to show is there (the split's two networks; coverage mode: the lattice).
    Yields the files written (``map``)."""
    files: dict[str, str] = {}
    if web is None:
        yield files
        return
    server = live_server(mission.station, mission.config, None, "the demo flies its own script")
    port = await server.start(web.host, web.port)
    url = web.url(port)
    mission.say(f"map: {url}")
    opening = asyncio.create_task(camera.open(url)) if camera is not None else None
    shots: list[asyncio.Task] = []

    async def picture() -> None:
        path = out / "map.png"
        try:
            await opening
            files["map"] = str(await camera.snap(path))
        except Exception as err:  # a browser that fails must not fail the flight
            mission.say(f"no map picture: {type(err).__name__}: {err}")
        with contextlib.suppress(Exception):  # its CPU back to the fleet for the rest
            await asyncio.wait_for(camera.close(), 15)

    def after(name: str) -> None:
        if name == ("form" if coverage else "split") and opening is not None and not shots:
            shots.append(asyncio.create_task(picture()))

    mission.after_phase = after
    try:
        yield files
    finally:
        if shots:
            await asyncio.wait(shots, timeout=60)
        elif opening is not None:  # stopped before the picture
            opening.cancel()
            await asyncio.wait([opening], timeout=10)
            if opening.done() and not opening.cancelled():
                opening.exception()  # seen: no picture was due
        await server.close()


def simulated_edr(config: Config, recording: Path, seed: int) -> tuple[float, float]:
    """(EDR, duration) of ``simulate --algorithm vf-coverage`` on the config the flight
    flew, the same seed and the recording's window (``flight_window``, over which
    ``swarmctl analyze --events-model`` draws its events: so the very same events)."""
    rec = read_recording(recording)
    _, duration = flight.flight_window(rec)
    duration = max(duration, config.sim.dt_s)
    sim_config = config.with_overrides({"sim.duration_s": duration})
    outcome = simulate(sim_config, "vf-coverage", EventModel.STATIC, [seed])
    return float(outcome.result.edr[0]), duration


def evaluate(
    config: Config, recording: Path, out: Path, seed: int, result: DemoResult
) -> dict[str, str]:
    """EDR of the recorded flight against static events generated for it (saved, so that
    ``swarmctl analyze`` reproduces it)."""
    rec = read_recording(recording)
    events, t0 = flight.flight_events(rec, config, EventModel.STATIC, seed)  # as analyze
    events_path = out / "events.json"
    flight.save_events(events_path, events, t0)
    analysis = flight.analyze(rec, events, t0=t0)
    result.edr, result.delivered_edr = analysis.edr, analysis.delivered_edr
    plot = flight.plot_flight(analysis, out / "flight.png")
    return {"recording": str(recording), "events": str(events_path), "plot": str(plot)}

