"""The query parameters of a mix, and the mixing API's typed responses."""

from __future__ import annotations

import datetime as dt
import math
from typing import Annotated, Any, Literal

from fastapi import Depends, Query
from pydantic import BaseModel, Field

from service.api.params import aware, csv
from service.errors import Unprocessable
from service.mixing import manifest
from service.mixing.eligibility import Filters
from service.weightsets.schemas import check_group_by


def temperature(name: str, value: str | None) -> float | None:
    """A temperature: a number >= 0, or inf (uniform). NaN and negatives are a 422."""
    if value is None or value.strip() == "":
        return None
    try:
        number = float(value)
    except ValueError:
        raise Unprocessable(f"{name} must be a number >= 0 or inf, got {value!r}") from None
    if math.isnan(number) or number < 0:
        raise Unprocessable(f"{name} must be a number >= 0 or inf, got {value!r}")
    return number


class MixQuery:
    """The query parameters of a mix, shared by GET /mix and POST /mixes."""

    def __init__(
        self,
        strategy: Literal[
            "uniform", "proportional", "temperature", "task-balanced", "quality-weighted", "weights"
        ] = "temperature",
        T: Annotated[
            str | None, Query(description="temperature; p ∝ n^(1/T); inf: uniform")
        ] = None,
        alpha: Annotated[
            float | None,
            Query(description="exponent instead of T (1/T); finite", allow_inf_nan=False),
        ] = None,
        n: Annotated[int, Query(ge=1, le=10_000_000)] = 1000,
        seed: Annotated[int, Query(ge=0, le=2**63 - 1)] = 0,
        datasets: Annotated[str | None, Query(description="comma-separated")] = None,
        embodiments: Annotated[str | None, Query(description="comma-separated")] = None,
        tasks: Annotated[str | None, Query(description="comma-separated")] = None,
        created_after: dt.datetime | None = None,
        created_before: dt.datetime | None = None,
        tolerate: Annotated[
            str | None, Query(description="flag reasons that do not exclude")
        ] = None,
        exclude: Annotated[
            str | None, Query(description="only these flag reasons exclude (default: all)")
        ] = None,
        keep_failed_fraction: Annotated[
            float | None, Query(ge=0, le=1, allow_inf_nan=False)
        ] = None,
        size_by: Literal["episodes", "steps"] = "episodes",
        max_epochs: Annotated[float | None, Query(gt=0, allow_inf_nan=False)] = None,
        allocation: Literal["exact", "multinomial"] = "exact",
        replacement: bool = False,
        trim: Annotated[bool, Query(description="add keep ranges without idle head/tail")] = False,
        stats: Annotated[
            bool, Query(description="per-dataset normalisation statistics of the chosen episodes")
        ] = True,
        group_by: Annotated[
            str | None,
            Query(
                description="what the weights are over: dataset (default), task, embodiment, "
                "robot_id, operator, or a metadata key; strategy=weights: the set's"
            ),
        ] = None,
        within: Annotated[
            Literal["proportional", "equal"],
            Query(description="a group's weight over its datasets: by eligible episodes, or equal"),
        ] = "proportional",
        weight_set: Annotated[
            str | None, Query(max_length=200, description="strategy=weights: the stored set")
        ] = None,
        weight_set_version: Annotated[
            int | None, Query(ge=1, le=2**31 - 1, description="default: the set's latest version")
        ] = None,
        missing: Annotated[
            Literal["zero", "uniform", "proportional", "temperature"],
            Query(description="strategy=weights: what groups the set does not list get"),
        ] = "zero",
        budget: Annotated[
            float | None,
            Query(gt=0, le=1, allow_inf_nan=False, description="take at most this fraction"),
        ] = None,
        budget_steps: Annotated[
            int | None, Query(ge=1, description="take at most this many steps")
        ] = None,
    ) -> None:
        t = temperature("T", T)
        if t is not None and alpha is not None:
            raise Unprocessable("give T or alpha, not both")
        uses_t = strategy == "temperature" or (strategy == "weights" and missing == "temperature")
        if not uses_t and (t is not None or alpha is not None):
            raise Unprocessable(f"T and alpha apply to strategy=temperature, not {strategy}")
        if (strategy == "weights") != (weight_set is not None):
            raise Unprocessable("strategy=weights needs weight_set=NAME (and only it uses one)")
        if budget is not None and budget_steps is not None:
            raise Unprocessable("give budget or budget_steps, not both")
        if group_by is not None:
            try:
                check_group_by(group_by)
            except ValueError as exc:
                raise Unprocessable(str(exc)) from None
        self.group_by = group_by  # as asked; strategy=weights takes the set's
        self.params = manifest.MixParams(
            strategy=strategy,
            T=t,
            alpha=alpha,
            n=n,
            seed=seed,
            size_by=size_by,
            max_epochs=max_epochs,
            allocation=allocation,
            replacement=replacement,
            trim=trim,
            stats=stats,
            group_by=group_by or "dataset",
            within=within,
            weight_set=weight_set,
            weight_set_version=weight_set_version,
            missing=missing,
            budget=budget,
            budget_steps=budget_steps,
        )
        self.filters = Filters(
            datasets=csv(datasets, "datasets"),
            embodiments=csv(embodiments, "embodiments"),
            tasks=csv(tasks, "tasks"),
            created_after=aware(created_after),
            created_before=aware(created_before),
            tolerate=frozenset(csv(tolerate)),
            exclude_only=frozenset(csv(exclude, "exclude")) if exclude is not None else None,
            keep_failed_fraction=keep_failed_fraction,
            quality=strategy == "quality-weighted",
            trim=trim,
            group_by=group_by or "dataset",
        )


MixDep = Annotated[MixQuery, Depends()]


class WeightTableOut(BaseModel):
    sizes: dict[str, float] = Field(description="what n_i counts per dataset (size_by)")
    size_by: Literal["episodes", "steps"]
    temperatures: dict[str, dict[str, float]] = Field(
        description="per temperature (as given; `inf` for uniform), each dataset's weight"
    )


class MixChangeOut(BaseModel):
    revision: int = Field(description="the edit's label revision")
    field: str
    previous: Any
    value: Any
    editor: str
    note: str
    at: str


class EditedEpisodeOut(BaseModel):
    episode_id: str
    labels_then: dict[str, Any] = Field(description="its labels when the manifest was stored")
    changes: list[MixChangeOut]


class MixChangesOut(BaseModel):
    mix_id: str
    stored_at_revision: int = Field(description="the newest edit when it was stored")
    revision_now: int
    deleted: list[str] = Field(description="its episodes deleted since")
    edited: list[EditedEpisodeOut] = Field(description="its episodes edited since, by id")
    edited_total: int
    truncated: bool = Field(description="true when more episodes were edited than listed")
