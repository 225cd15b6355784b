"""The fault campaign's markdown: one row per fault, then the whole run (for BENCHMARKS.md)."""

from __future__ import annotations

import math

HEAD = (
    "| fault | what | re-formed after | formed during | live / in network after "
    "| roots in one channel, most: agents / GCS | longest >= 2 roots: agents / GCS "
    "| outside fence | fastest setpoint | setpoints/s min "
    "| commands ok / refused / timed out | retried queries | runs per id, most |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _s(x: object) -> str:
    return "-" if not isinstance(x, int | float) or math.isnan(x) else f"{x:.1f} s"


def _hz(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.1f}"


def row(r: dict) -> str:
    reformed = (
        f"{r['reformed_after_s']:.1f} s"
        if r["reformed_after_s"] is not None
        else f"not within {r['reform_deadline_s']:g} s"
    )
    bound = r["multi_root_bound_s"]
    over = "" if r["multi_root_within_bound"] else f" (over {bound:g} s)"
    c = r["commands"]
    runs = r["runs"]
    twice = f" ({len(runs['applied_twice'])} twice)" if runs["applied_twice"] else ""
    out = r["outside_fence"]
    what = r["what"] + "".join(
        f", {k} {r['extra'][k]}" for k in ("victim", "held") if r["extra"].get(k) is not None
    )
    return (
        f"| {r['name']} | {what} | {reformed} | {r['formed_during_pct']:.0f}% "
        f"| {r['live_end']} / {r['in_network_end']} "
        f"| {r['multi_root_agents_most']} / {r['multi_root_gcs_most']} "
        f"| {_s(r['multi_root_agents_s'])} / {_s(r['multi_root_gcs_s'])}{over} "
        f"| {len(out)}{' ' + str(out) if out else ''} "
        f"| {r.get('max_setpoint_m_s', math.nan):.2f} m/s "
        f"| {_hz(r.get('setpoints_hz_min', math.nan))} "
        f"| {c.get('ok', 0)} / {c.get('refused', 0)} / {c.get('timed out', 0)} "
        f"| {runs['retried']} | {runs['max_runs_per_agent_and_id']}{twice} |"
    )


def table(result: dict) -> str:
    return "\n".join([HEAD, *(row(r) for r in result["rows"])])


def whole_run(result: dict) -> str:
    rows = result["rows"]
    rates = [r["setpoints_hz_min"] for r in rows if not math.isnan(r["setpoints_hz_min"])]
    over = sorted({i for r in rows for i in r["over_s_max"]})
    outside = sorted({i for r in rows for i in r["outside_fence"]})
    runs, rec = result["runs_all"], result["recording"]
    lines = [
        f"- duration {result['duration_s'] / 60:.1f} min, {result['count']} drones, "
        f"seed {result['seed']}; crashed {result['victims']['kill']}",
        f"- setpoints/s, minimum over the vehicles in the network through a whole window: "
        f"{min(rates, default=math.nan):.1f}",
        f"- fastest setpoint any vehicle received: "
        f"{max(r['max_setpoint_m_s'] for r in rows):.2f} m/s; vehicles above S_max: "
        f"{len(over)}; vehicles ever outside the geofence: {len(outside)}",
        f"- gossip faults: {result['gossip_faults']}",
        f"- commands: {runs['commands']} ids, {runs['queries']} queries, {runs['retried']} "
        f"retried with the same id; handler runs {runs['handler_runs']}; most runs of one "
        f"id on one agent: {runs['max_runs_per_agent_and_id']}; applied twice: "
        f"{runs['applied_twice'] or 'none'}",
    ]
    if "lines" in rec:
        lines.append(
            f"- recording (gcs record SIGKILLed and restarted with --append): {rec['lines']} "
            f"lines, {rec['headers']} header, {rec['resume_lines']} resume line, "
            f"{rec['torn_or_bad_lines']} torn or bad; gap {rec['gap_s']:.2f} s (kill -> "
            f"first line again {rec['down_s']:.2f} s, {rec['reference_in_gap']} messages "
            f"of the reference in it); of {rec['checked']} reference messages outside the "
            f"down window, {rec['missing']} missing {rec['missing_examples'] or ''}"
        )
    else:
        lines.append(f"- recording: {rec}")
    return "\n".join(lines)
