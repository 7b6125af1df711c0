"""Request and response models of ``/api/configurations`` (vcmrig.configuration)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from vcmrig.api.schemas import Out, Strict
from vcmrig.configuration.contents import NAME_RE

NAME_FIELD = Field(
    min_length=1,
    max_length=64,
    pattern=NAME_RE.pattern,
    description="Configuration name: letters, digits, '_', '.', '-' (not current/diff/latest).",
    examples=["baseline"],
)
CONTENTS_DESCRIPTION = (
    "The document: schema (1), gains {kp [V/m], ki [V/(m s)], kd [V s/m], d_filter_tau [s], "
    "kaw [1/s], anti_windup}, compensation {inertia, viscous, coulomb, adaptive, discrete, "
    "integrator_release, source}, profile {kind, duration [s]}, estimators {name: every "
    "EstimatorConfig field but name and theta0}."
)


class ConfigurationSave(Strict):
    """Save a new version of ``name``: the live configuration (default), a saved one
    (``base``), either with ``changes``, or complete ``contents``."""

    name: str = NAME_FIELD
    note: str = Field("", max_length=500, description="Free text kept with the version.")
    contents: dict[str, Any] | None = Field(None, description=CONTENTS_DESCRIPTION)
    base: str | None = Field(
        None,
        min_length=1,
        max_length=200,
        description="Start from: current (the live stack, default), NAME, NAME@VERSION, hash:HEX.",
    )
    changes: dict[str, Any] | None = Field(
        None,
        max_length=200,
        description='Dotted fields to change on the base, e.g. {"gains.kp": 3000, '
        '"estimators.rls.lam": 0.995}.',
    )

    @model_validator(mode="after")
    def _contents_or_base(self) -> ConfigurationSave:
        if self.contents is not None and (self.base is not None or self.changes is not None):
            raise ValueError("give either contents or base/changes, not both")
        return self


class VersionSummary(Out):
    name: str
    version: int = Field(description="1, 2, ...: every save of a name adds one; never changed.")
    hash: str = Field(description="sha256 of the canonical JSON of the contents.")
    created_at: float = Field(description="Unix time of the save [s].")
    note: str
    origin: str = Field(description="Where the contents came from: live:<rig>, contents, ...")


class ConfigurationSummary(VersionSummary):
    versions: int = Field(description="Number of versions of this name.")


class ConfigurationVersion(VersionSummary):
    contents: dict[str, Any] = Field(description=CONTENTS_DESCRIPTION)
    same_as: list[str] = Field(
        default_factory=list, description="Other saved versions with the same contents."
    )


class ConfigurationList(Out):
    items: list[ConfigurationSummary] = Field(description="Every name, newest first.")


class ConfigurationDetail(Out):
    name: str
    versions: list[VersionSummary]
    latest: ConfigurationVersion


class CurrentConfiguration(Out):
    rig_id: str
    hash: str
    contents: dict[str, Any]
    saved_as: list[str] = Field(description="Saved versions (name@version) with these contents.")


class Change(Out):
    path: str = Field(description="Dotted field, e.g. gains.kp or estimators.rls.lam.")
    a: Any = None
    b: Any = None
    side: Literal["both", "a", "b"] = Field(
        description="both; or a / b: only that side has the estimator (the other is null)."
    )


class DiffSide(Out):
    ref: str
    hash: str
    labels: list[str] = Field(description="Saved versions with these contents.")
    contents: dict[str, Any]


class ConfigurationDiff(Out):
    a: DiffSide
    b: DiffSide
    equal: bool
    changes: list[Change]


class LoadOut(Out):
    name: str
    version: int
    hash: str = Field(description="The loaded version's hash.")
    applied: dict[str, dict[str, Any]] = Field(
        description="Per section (gains, profile, estimators.<name>, compensation) the fields sent."
    )
    changes: list[Change] = Field(description="What differed before the load (a: before).")
    unchanged: bool = Field(description="The stack already had this configuration.")
    readback_hash: str = Field(
        description="Hash of the configuration read back after the load (what moves record)."
    )
    matches: bool = Field(description="The read-back equals the version (its estimators).")
    mismatches: list[Change]
    not_in_configuration: list[str] = Field(
        description="Running estimators the configuration does not name (left as they are)."
    )


class RecordedConfiguration(Out):
    hash: str
    moves: int = Field(description="Recorded moves that ran with it.")
    first: float = Field(description="Unix time of the first of those moves [s].")
    last: float = Field(description="Unix time of the last [s].")
    labels: list[str] = Field(description="Saved versions with these contents.")


class RecordedConfigurations(Out):
    items: list[RecordedConfiguration] = Field(description="Most recently used first.")
