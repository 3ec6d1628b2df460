"""One frame clock per episode, and every stream put on it.

Without `fps` the clock is the action stream's own (trimmed to the keep range when asked): a
frame is an action message, and the state and each camera contribute the sample nearest in
time when it lies within half an action period. A stream with a frame farther than that from
any sample cannot be aligned without inventing values; it is reported, never interpolated.

With `fps` the clock is a uniform grid from the first kept action to the last: actions are
held (the latest at or before each tick, as a controller would have applied it), states are
linearly interpolated between their samples, and cameras give the nearest frame. A stream
whose samples leave a tick uncovered (a gap longer than a period of the grid or of the stream
itself) is reported the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from winnow_client.export.source import F64, I64, SourceEpisode


@dataclass
class Frames:
    time_ns: I64  # the clock, absolute log time
    action: F64
    state: F64 | None
    images: dict[str, list[bytes]]
    weight: F64  # per frame: curation weight x repeats (0 in an untrimmed idle head/tail)
    unaligned: dict[str, str] = field(default_factory=dict)  # stream -> why not
    held: dict[str, int] = field(default_factory=dict)  # stream -> frames held (dropped samples)

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    @property
    def seconds(self) -> F64:
        return np.asarray((self.time_ns - self.time_ns[0]) / 1e9, dtype=np.float64)


def median_period_ns(times: I64) -> float:
    d = np.diff(times)
    d = d[d > 0]
    return float(np.median(d)) if d.size else 0.0


def _nearest(times: I64, at: I64) -> tuple[npt.NDArray[np.intp], I64]:
    """Index of the sample nearest each of `at`, and its distance in ns."""
    right = np.clip(np.searchsorted(times, at), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    pick = np.where(np.abs(times[left] - at) <= np.abs(times[right] - at), left, right)
    return pick, np.abs(times[pick] - at)


HELD_MAX = 0.05  # of an episode's frames: isolated dropped samples, held from a neighbour


def _too_far(
    distance: I64, tolerance: float, name: str, held: dict[str, int], key: str
) -> str | None:
    """Why the stream cannot be aligned, or None. Isolated dropped samples (a frame whose
    nearest sample is one period away rather than none) are held from that neighbour when
    they are few, and counted in `held`, so the report says so."""
    far = distance > tolerance
    bad = int(np.count_nonzero(far))
    if not bad:
        return None
    one_off = int(np.count_nonzero(far & (distance <= 3 * tolerance)))
    if one_off == bad and bad <= HELD_MAX * distance.size:
        held[key] = bad
        return None
    return (
        f"{bad} of {distance.size} frames have no {name} within "
        f"{tolerance / 1e6:.1f} ms (the farthest is {float(distance.max()) / 1e6:.1f} ms away)"
    )


def _selection(ep: SourceEpisode, trim: bool) -> tuple[int, int]:
    n = int(ep.action_ns.shape[0])
    if ep.keep is None:
        return 0, n
    lo, hi = max(0, min(n, ep.keep[0])), max(0, min(n, ep.keep[1]))
    if trim and hi > lo:
        return lo, hi
    return 0, n


def build(ep: SourceEpisode, fps: float | None, trim: bool) -> Frames:
    """The episode on one clock. Raises ValueError when it has fewer than two actions."""
    if ep.action_ns.shape[0] < 2:
        raise ValueError(f"episode {ep.key}: fewer than two action messages")
    lo, hi = _selection(ep, trim)
    act_ns, act = ep.action_ns[lo:hi], ep.action[lo:hi]
    unaligned: dict[str, str] = {}
    held: dict[str, int] = {}
    if fps is None:
        clock = act_ns
        action = act
        tolerance = median_period_ns(ep.action_ns) / 2 + 1_000  # 1 µs for rounded clocks
    else:
        step = 1e9 / fps
        ticks = int(np.floor((act_ns[-1] - act_ns[0]) / step + 1e-9)) + 1
        clock = act_ns[0] + np.rint(np.arange(ticks) * step).astype(np.int64)
        latest = np.searchsorted(act_ns, clock, side="right") - 1
        action = act[latest]
        tolerance = step
    state = None
    if ep.state is not None and ep.state_ns is not None and ep.state_ns.size:
        if fps is None:
            pick, distance = _nearest(ep.state_ns, clock)
            why = _too_far(distance, tolerance, "state sample", held, "observation.state")
            state = ep.state[pick] if why is None else None
        else:
            _, distance = _nearest(ep.state_ns, clock)
            why = _too_far(
                distance, max(tolerance, median_period_ns(ep.state_ns)), "state sample", {}, ""
            )
            if why is None:
                state = np.stack(
                    [
                        np.interp(clock, ep.state_ns, ep.state[:, d])
                        for d in range(ep.state.shape[1])
                    ],
                    axis=1,
                ).reshape(clock.size, ep.state.shape[1])
        if why is not None:
            unaligned["observation.state"] = why
    elif ep.state_ns is not None:
        unaligned["observation.state"] = "no state messages"
    images: dict[str, list[bytes]] = {}
    for name, cam in ep.cameras.items():
        if not cam.frames:
            unaligned[name] = "no frames"
            continue
        pick, distance = _nearest(cam.times_ns, clock)
        limit = tolerance if fps is None else max(tolerance, median_period_ns(cam.times_ns))
        why = _too_far(distance, limit, f"{name} frame", held if fps is None else {}, name)
        if why is None:
            images[name] = [cam.frames[i] for i in pick.tolist()]
        else:
            unaligned[name] = why
    weight = np.full(clock.size, float(ep.weight) * ep.repeats)
    if not trim and ep.keep is not None:
        # Untrimmed: the idle head and tail stay, weighted 0 so a weighted sampler skips them.
        k0, k1 = ep.action_ns[min(ep.keep[0], ep.action_ns.size - 1)], ep.keep[1]
        k1_ns = ep.action_ns[min(max(k1 - 1, 0), ep.action_ns.size - 1)]
        weight[(clock < k0) | (clock > k1_ns)] = 0.0
    return Frames(clock, action, state, images, weight, unaligned, held)
