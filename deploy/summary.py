"""Human-readable run summaries."""

from __future__ import annotations

from world.faults import AT_FORMATION
from world.metrics import format_out_of_slot


def format_summary(s: dict) -> str:
    def t(x):
        return "-" if x is None else f"{x:.1f} s"

    out = format_out_of_slot(s.get("out_of_slot"))
    lines = [
        f"scenario {s['scenario']}  seed {s['seed']}  robots {s['robots']}  mode {s['mode']}  "
        f"R {s['sensing_radius_m']:g} m  variant {s.get('variant', 'default')}",
        f"  success        {'yes' if s['success'] else 'no'}",
        f"  formed at      {t(s['formed_at_s'])} (first formed {t(s['first_formed_at_s'])}, "
        f"disturbances over {t(s['settled_at_s'])})",
        # at the last tick: a run gone on past its formation (faults) may end with its V broken again, success yes
        f"  in slot        {s['in_slot']}/{s['alive'] - 1} followers at the end; left {s['left']}, right {s['right']}",
        *([f"  out of slot    {out}"] if out else []),
        f"  contacts       {s['contacts']}  min separation {s['min_separation_m']} m",
        f"  simulated      {s['sim_time_s']:.1f} s{_ended_words(s)} in {s['wall_time_s']:.1f} s wall "
        f"({s['robot_steps_per_s'] or 0:,.0f} robot-steps/s)",
    ]
    lines += [f"  {'disturbances' if i == 0 else '':<14} {d}"
              for i, d in enumerate(disturbance_lines(s.get("disturbances")))]
    if "late_command_fraction" in s:  # realtime: the robots that could not keep up with the world's clock
        latency = ("no command came" if s["latency_p50_ms"] is None
                   else f"p50 {s['latency_p50_ms']:.0f} ms, p99 {s['latency_p99_ms']:.0f} ms")
        lines.append(f"  late commands  {100 * s['late_command_fraction']:.1f} % missed their tick; sense to command "
                     f"{latency}")
        if s.get("unanswered_frame_fraction"):  # a robot behind skips frames come past their deadline
            lines.append(f"  {'':<14} {100 * s['unanswered_frame_fraction']:.1f} % of the frames never answered "
                         "(skipped by robots behind, or lost with a robot)")
    if "recorded_ticks" in s:
        n = s["recorded_ticks"]
        lines.append(f"  recorded       {n} of {s['ticks'] + 1} ticks" if n is not None else
                     "  recorded       ? (the logger gave no account)")
    if "code" in s:  # what made the run (world/fingerprint.py): vform stats' word for the code
        lines.append(f"  code           {s['code']}" + (f"  scenario {s['scenario_id']}" if "#" in s["scenario_id"]
                                                        else ""))
    if s.get("other_code_robots"):  # started with --other-code: the run is not all of the code above
        lines.append("  other code     " + ", ".join(f"robot {i} ({c})" for i, c in s["other_code_robots"].items()))
    for key in ("processes_started", "processes_left", "missed_ticks", "bad_messages", "run_dir"):
        if key in s:
            lines.append(f"  {key.replace('_', ' '):<14} {s[key]}")
    return "\n".join(lines)


def _ended_words(s: dict) -> str:
    return {"formed": " (formed and held)", "duration": " (to --duration)", "interrupted": " (interrupted)",
            "time limit": f" (to its time limit, {s.get('time_limit_s', 0):g} s)"}.get(s.get("ended"), "")


def disturbance_lines(disturbances) -> list[str]:
    """Kills, hangs, new leaders: when, and the re-formation after each (a summary's, or vform report's)."""
    return [f"{d['time_s']:.1f} s {d['text']}: " + ("not re-formed" if d.get("time_to_reform_s") is None
                                                      else f"re-formed after {d['time_to_reform_s']:.1f} s")
            for d in disturbances or ()]


def unfired_faults(faults, summary: dict) -> list[str]:
    """The faults asked for that did not happen, or not whole: scheduled past the run's end, or at a formation that
    never came (a --kill 3@50 in a run of --duration 30 gave a summary with no kill in it, and nothing said so).
    None of them for a run that ended before its first tick."""
    end_s, formed_s = summary.get("sim_time_s"), summary.get("first_formed_at_s")
    if end_s is None:
        return []
    said = []
    for f in faults:
        what = (f"kill of {f.count} random followers" if f.kind == "kill_random" else
                f"hang of robot {f.robot} for {f.hold_s:g} s" if f.hold_s else f"{f.kind} of robot {f.robot}")
        if f.time_s == AT_FORMATION:
            if formed_s is None:
                said.append(f"the {what} at the formation did not happen: the swarm never formed")
            elif f.hold_s and formed_s + f.hold_s > end_s:
                said.append(f"the {what} from the formation ({formed_s:g} s) had not ended when the run did "
                            f"({end_s:g} s)")
        elif f.time_s > end_s + 1e-9:
            said.append(f"the {what} at {f.time_s:g} s did not happen: the run ended at {end_s:g} s")
        elif f.hold_s and f.time_s + f.hold_s > end_s + 1e-9:
            said.append(f"the {what} from {f.time_s:g} s had not ended when the run did ({end_s:g} s)")
    return said
