"""Suggest domain weights from Winnow's own data: a CPU stand-in for Re-Mix / DoReMi. Pure numpy.

What it does. Each group's episodes give behaviour-cloning pairs: the input is the state at
a step (the latest observation, when there is an observation stream) and the previous action,
the target is the action. Actions are z-scored per group (Re-Mix normalises each dataset's
actions, so groups with large action ranges do not dominate), inputs over all groups. Rows are
split into a training and a held-out half with the seed.

- The reference for a group is the best *linear* policy for that group alone (ridge, fitted on
  its training rows): its held-out loss is what a linear proxy can reach on that group.
- The proxy is one shared linear policy fitted on every group's training rows, each group
  weighted by the current mixture weight (ridge with row weights).
- A group's excess loss is the proxy's held-out loss minus the reference's, floored at 0: how
  much the group loses by sharing one policy with the others under these weights. Noise no
  linear policy can fit raises both losses alike and earns no weight; a group whose behaviour
  the others crowd out earns more.
- Weights move by an exponentiated-gradient step on the excess losses, are smoothed toward the
  initial weights (`smoothing`), and the result is their running average over the steps —
  Re-Mix's and DoReMi's update, with the proxy refitted in closed form at every step.

What it is not: the paper's proxy is a ResNet/diffusion policy trained on images on GPUs for
hundreds of thousands of steps; this one sees low-dimensional streams only and is linear. It
finds groups whose low-dimensional behaviour conflicts with the rest, not groups that are
visually diverse. Treat its output as a suggestion to compare against (docs/mixing.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
RIDGE = 1e-3  # relative to the mean diagonal of XᵀX: keeps fits stable with few rows


@dataclass(frozen=True)
class GroupData:
    inputs: F64  # (rows, d_in)
    targets: F64  # (rows, d_out)


@dataclass(frozen=True)
class Learned:
    weights: dict[str, float]  # the running average: the suggestion
    final: dict[str, float]  # the last step's weights
    excess: dict[str, float]  # the last step's excess loss per group
    reference_loss: dict[str, float]
    rows: dict[str, int]


def pairs(actions: F64, state: F64 | None) -> GroupData:
    """BC pairs of one episode: (state at t, action at t-1) -> action at t. `state` is
    aligned to the actions already (one row per action), or None."""
    if actions.shape[0] < 2:
        return GroupData(np.empty((0, 0)), np.empty((0, actions.shape[1])))
    prev = actions[:-1]
    inputs = prev if state is None else np.concatenate([state[1:], prev], axis=1)
    return GroupData(inputs, actions[1:])


def _pad(a: F64, width: int) -> F64:
    if a.shape[1] == width:
        return a
    out = np.zeros((a.shape[0], width))
    out[:, : min(width, a.shape[1])] = a[:, :width]
    return out


def _ridge(x: F64, y: F64, w: F64) -> F64:
    """Weighted ridge with an intercept column: argmin Σ w_i |x_i β − y_i|² + λ|β|²."""
    xb = np.concatenate([x, np.ones((x.shape[0], 1))], axis=1)
    xw = xb * w[:, None]
    gram = xb.T @ xw
    lam = RIDGE * max(float(np.trace(gram)) / gram.shape[0], 1e-12)
    beta: F64 = np.linalg.solve(gram + lam * np.eye(gram.shape[0]), xw.T @ y)
    return beta


def _loss(beta: F64, x: F64, y: F64) -> float:
    xb = np.concatenate([x, np.ones((x.shape[0], 1))], axis=1)
    return float(np.mean((xb @ beta - y) ** 2)) if x.shape[0] else 0.0


def learn(
    data: Mapping[str, Sequence[GroupData]],
    *,
    steps: int = 50,
    seed: int = 0,
    step_size: float = 1.0,
    smoothing: float = 1e-3,
    initial: Mapping[str, float] | None = None,
) -> Learned:
    """Weights over the groups of `data` (group -> its episodes' pairs)."""
    names = sorted(g for g, eps in data.items() if sum(e.targets.shape[0] for e in eps) >= 4)
    if len(names) < 2:
        raise ValueError("learning weights needs at least two groups with data")
    rng = np.random.default_rng([seed, 0x4C52])
    d_in = max(e.inputs.shape[1] for g in names for e in data[g])
    d_out = max(e.targets.shape[1] for g in names for e in data[g])
    train: list[tuple[F64, F64]] = []
    held: list[tuple[F64, F64]] = []
    for g in names:
        x = np.concatenate([_pad(e.inputs, d_in) for e in data[g] if e.targets.shape[0]])
        y = np.concatenate([_pad(e.targets, d_out) for e in data[g] if e.targets.shape[0]])
        mu, sd = y.mean(axis=0), y.std(axis=0)
        y = (y - mu) / np.where(sd > 1e-12, sd, 1.0)
        order = rng.permutation(x.shape[0])
        cut = max(2, x.shape[0] // 2)
        train.append((x[order[:cut]], y[order[:cut]]))
        held.append((x[order[cut:]], y[order[cut:]]))
    allx = np.concatenate([t[0] for t in train])
    mean, std = allx.mean(axis=0), allx.std(axis=0)
    std = np.where(std > 1e-12, std, 1.0)

    def norm(a: F64) -> F64:
        out: F64 = (a - mean) / std
        return out

    train = [(norm(x), y) for x, y in train]
    held = [(norm(x), y) for x, y in held]
    reference = np.array(
        [_loss(_ridge(x, y, np.ones(x.shape[0])), hx, hy) for (x, y), (hx, hy) in
         zip(train, held, strict=True)]
    )  # fmt: skip
    k = len(names)
    u = np.array([float((initial or {}).get(g, 1.0)) for g in names])
    u = u / u.sum()
    alpha = u.copy()
    average = np.zeros(k)
    excess = np.zeros(k)
    x_all = np.concatenate([x for x, _ in train])
    y_all = np.concatenate([y for _, y in train])
    sizes = np.array([x.shape[0] for x, _ in train], dtype=np.float64)
    owner = np.repeat(np.arange(k), sizes.astype(np.int64))
    for _ in range(steps):
        row_w = (alpha / sizes)[owner]  # each group's rows carry its mixture weight in all
        beta = _ridge(x_all, y_all, row_w * row_w.size)
        losses = np.array([_loss(beta, hx, hy) for hx, hy in held])
        excess = np.maximum(losses - reference, 0.0)
        logits = np.log(alpha) + step_size * excess
        alpha = np.exp(logits - logits.max())
        alpha = alpha / alpha.sum()
        alpha = (1 - smoothing) * alpha + smoothing * u
        average += alpha
    average /= max(steps, 1)
    return Learned(
        weights=dict(zip(names, average.tolist(), strict=True)),
        final=dict(zip(names, alpha.tolist(), strict=True)),
        excess=dict(zip(names, excess.tolist(), strict=True)),
        reference_loss=dict(zip(names, reference.tolist(), strict=True)),
        rows={g: int(s) for g, s in zip(names, sizes.tolist(), strict=True)},
    )
