"""Why a run stopped where it did, in its summary: the in-process engine's (vform sim), the world process's
(vform run, vform world) and the launcher's for a world that wrote none say it alike."""

from __future__ import annotations

ENDINGS = ("formed", "time limit", "duration", "interrupted")


def note_ending(summary: dict, time_limit_s: float, duration_s: float | None, past_formation: bool) -> None:
    """The summary's time_limit_s and ended: why the run stopped where it did, one of ENDINGS. A summary with
    success "no" read later did not say whether the swarm ran out of its time limit or was cut short by
    --duration. ended is None for a run that never ticked, or stopped otherwise (its world failed: the summary's
    error says so). past_formation: the run was to go on past its formation (faults, --keep-going)."""
    end_s = summary.get("sim_time_s")
    if summary.get("interrupted"):
        ended = "interrupted"
    elif end_s is None or summary.get("error"):
        ended = None
    elif summary.get("formed_at_s") is not None and not past_formation:
        ended = "formed"
    elif duration_s is not None and end_s >= duration_s - 1e-9:
        ended = "duration"
    else:
        ended = "time limit" if end_s >= time_limit_s - 1e-9 else None
    summary.update(time_limit_s=time_limit_s, ended=ended)
