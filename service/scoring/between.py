"""The core scorer's rules that compare the action and observation streams, or a stream with
the steps a trainer keeps: observations that start late or stop early, a joint whose reading
holds while its command sweeps on (service/scoring/stuck.py), and frozen stretches inside the
kept steps. Streams timed by different clocks are compared on log time."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from service.mcapio.decode import DecodedEpisode, Stream
from service.scoring import metrics as m
from service.scoring import stuck
from service.scoring.policy import Policy
from service.scoring.registry import Flag


def on_log_time(episode: DecodedEpisode, role: str) -> int:
    """What to add to the role's times to put them on log time: its clock's offset (0 on log
    time), so two roles timed by different clocks are compared on one."""
    offset = (episode.decoding.get(role) or {}).get("clock_offset_ns")
    return int(offset) if isinstance(offset, int | float) else 0


def edge_flags(
    episode: DecodedEpisode,
    action: Stream,
    obs: Stream,
    timings: dict[str, m.Timing],
    p: Policy,
    flags: list[Flag],
    out: dict[str, float | None],
) -> None:
    """Observations that start well after the first action or stop well before the last (a
    topic discovered late, a driver that crashed, a dropped link): the actions past either
    edge have no observation of their own, which no gap inside either stream shows."""
    ta, to = timings["action"], timings["observation"]
    if ta.start_ns is None or ta.end_ns is None or to.start_ns is None or to.end_ns is None:
        return
    a_shift, o_shift = on_log_time(episode, "action"), on_log_time(episode, "observation")
    first, last = to.start_ns + o_shift, to.end_ns + o_shift
    late = (first - ta.start_ns - a_shift) / 1e9
    early = (ta.end_ns + a_shift - last) / 1e9
    out["obs_start_lag_s"], out["obs_end_lead_s"] = late, early
    # A slow stream's first message can come one interval after the first action anyway.
    limit = max(p.observation_edge_seconds, 2 * (to.median_dt_s or 0.0))
    times = action.log_time_ns + a_shift
    n = len(action)
    if late > limit:
        before = int(np.searchsorted(times, first, side="left"))
        flags.append(
            Flag(
                "observation_late_start",
                late,
                limit,
                f"observation {obs.topic} starts {late:.1f} s after the first action: the "
                f"first {before} of {n} actions have no observation (a topic discovered late, "
                "a driver started late?)",
            )
        )
    if early > limit:
        after = n - int(np.searchsorted(times, last, side="right"))
        flags.append(
            Flag(
                "observation_early_stop",
                early,
                limit,
                f"observation {obs.topic} stops {early:.1f} s before the last action: the "
                f"last {after} of {n} actions have no observation newer than it (a driver "
                "that crashed, a dropped link?)",
            )
        )


def stuck_flag(
    episode: DecodedEpisode,
    action: Stream,
    obs: Stream,
    switches: npt.NDArray[np.bool_],
    p: Policy,
    flags: list[Flag],
    out: dict[str, float | None],
) -> None:
    """A joint whose reading holds still while its command sweeps on (service/scoring/stuck.py),
    both streams on log time."""
    joined = stuck.pairs(
        obs.names,
        action.names,
        p.action_kind == "absolute",
        obs.values.shape[1] if obs.values.ndim == 2 else 0,
        action.values.shape[1] if action.values.ndim == 2 else 0,
    )
    if not joined:
        return
    found = stuck.stuck_joints(
        obs.values,
        obs.log_time_ns + on_log_time(episode, "observation"),
        action.values,
        action.log_time_ns + on_log_time(episode, "action"),
        joined,
        obs.names,
        p.frozen_seconds,
        switches,
    )
    out["stuck_joint_s"] = max((f.seconds for f in found), default=0.0)
    if not found:
        return
    found.sort(key=lambda f: -f.seconds)
    said = "; ".join(
        f"{f.name} holds {f.value:.4g} for {f.seconds:.1f} s from {f.start_s:.1f} s while its "
        f"command moves {f.moved:.3g}"
        for f in found[:3]
    )
    more = f" (and {len(found) - 3} more)" if len(found) > 3 else ""
    flags.append(
        Flag(
            "stuck_joint",
            found[0].seconds,
            p.frozen_seconds,
            f"observation {obs.topic}: {said}{more} — a stuck encoder, a servo without torque "
            "or a jammed joint?",
        )
    )


def frozen_within(
    episode: DecodedEpisode, role: str, s: Stream | None, kept: tuple[int, int] | None
) -> float:
    """The role's longest run without change inside the kept steps (`kept`, on log time);
    over the whole stream when nothing moves at all (no keep range)."""
    if s is None or not len(s):
        return 0.0
    if kept is None:
        return m.longest_frozen_s(s.values, s.log_time_ns)[0]
    t = s.log_time_ns + on_log_time(episode, role)
    lo, hi = np.searchsorted(t, kept[0], side="left"), np.searchsorted(t, kept[1], side="right")
    return m.longest_frozen_s(s.values[lo:hi], s.log_time_ns[lo:hi])[0]


def frozen_text(streams: dict[str, Stream | None], within: dict[str, float], limit_s: float) -> str:
    """What a frozen stream looks like, in words: a stream that never changes says so (and
    what it holds), a stream that stops for a while says for how long."""
    constant = []
    for role, s in streams.items():
        v = None if s is None else s.values
        if v is not None and v.ndim == 2 and v.shape[0] >= 2 and bool(np.all(v == v[0])):
            held = "all zeros" if not np.any(v[0]) else f"held at {_values(v[0])}"
            constant.append(f"the {role} stream never changes ({held})")
    if constant:
        return "; ".join(constant)
    longest = max(within.items(), key=lambda kv: kv[1])
    return (
        f"the {longest[0]} stream stops changing for {longest[1]:.1f} s "
        f"(the policy allows {limit_s:g} s)"
    )


def _values(row: np.ndarray) -> str:
    shown = ", ".join(f"{x:.4g}" for x in row[:4].tolist())
    return f"[{shown}{', …' if row.size > 4 else ''}]"
