"""Job specs on the way into the queue: read, validate, resolve, submit.

``placeit submit`` and ``placeit batch`` read specs, resolve their scenario (a built-in
name or a YAML path becomes the full :class:`ScenarioSpec`, embedded in the stored
spec) and submit them; workers read a stored spec back with :func:`stored_job_spec`
and run it (:mod:`placeit.workers.pipeline`). Where the files go is
:class:`placeit.config.DataLayout`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from placeit.catalog import Job, JobQueue
from placeit.schemas.errors import validation_message, yaml_error_message
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec
from placeit.schemas.yaml_text import load_yaml

ScenarioLoader = Callable[[str], ScenarioSpec]


class InvalidJobSpec(ValueError):  # noqa: N818 - reads better than InvalidJobSpecError
    """A job spec that cannot run, with a message that says how to fix it."""


def read_yaml_mapping(path: Path, what: str) -> dict[str, Any]:
    """Reads a YAML file holding a mapping.

    Raises:
        InvalidJobSpec: The file is missing, unreadable, not YAML or not a mapping.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InvalidJobSpec(f"{what} file not found: {path}") from None
    except OSError as exc:
        raise InvalidJobSpec(f"cannot read {what} file {path}: {exc}") from exc
    try:
        data = load_yaml(text)
    except yaml.YAMLError as exc:
        raise InvalidJobSpec(yaml_error_message(exc, source=path)) from exc
    if not isinstance(data, dict):
        raise InvalidJobSpec(f"{path}: a {what} file must be a YAML mapping")
    return data


def format_validation_error(
    exc: ValidationError, source: str, model: type[BaseModel] | None = None
) -> str:
    """The problems of ``exc`` in one message naming ``source`` once.

    The key, what is wrong with it, and "did you mean …?" for a misspelt key
    (:mod:`placeit.schemas.errors`).
    """
    return validation_message(exc, source=source, model=model)


def parse_job_spec(data: Mapping[str, Any], source: str = "job spec") -> JobSpec:
    """Validates a job spec mapping.

    Raises:
        InvalidJobSpec: With every problem, field by field.
    """
    try:
        return JobSpec.model_validate(dict(data))
    except ValidationError as exc:
        raise InvalidJobSpec(format_validation_error(exc, source, JobSpec)) from None


def resolve_job_spec(
    spec: JobSpec,
    *,
    base_dir: Path | None = None,
    load: ScenarioLoader | None = None,
) -> JobSpec:
    """Embeds the scenario a spec names, so the stored job is self-contained.

    Args:
        spec: A job spec naming its scenario by built-in name or YAML path.
        base_dir: Relative scenario paths are relative to this folder (the spec file's).
        load: Name or path → scenario; default
            :func:`placeit.engine.scenarios.load_scenario`.

    Returns:
        The spec with ``scenario`` a :class:`ScenarioSpec` and ``scenario_ref`` the name
        or path given. An already resolved spec is returned unchanged.

    Raises:
        InvalidJobSpec: The scenario is unknown, missing or invalid, or the spec only
            has a ``scenario_id`` (the REST API resolves those from the catalogue).
    """
    if spec.is_resolved:
        return spec
    if not isinstance(spec.scenario, str):
        raise InvalidJobSpec(
            "this spec names its scenario by scenario_id, which only the REST API can "
            "resolve; on the command line give 'scenario: <built-in name or YAML path>'"
        )
    if load is None:
        from placeit.engine.scenarios import load_scenario

        load = load_scenario
    ref = spec.scenario
    target = ref
    if base_dir is not None and _looks_like_path(ref):
        candidate = Path(ref).expanduser()
        if not candidate.is_absolute():
            target = str((base_dir / candidate).resolve())
    try:
        scenario = load(target)
    except KeyError as exc:
        raise InvalidJobSpec(str(exc.args[0]) if exc.args else str(exc)) from None
    except ValidationError as exc:
        raise InvalidJobSpec(format_validation_error(exc, ref, ScenarioSpec)) from None
    except (ValueError, OSError) as exc:  # the message may name the file already
        text = str(exc)
        raise InvalidJobSpec(text if ref in text else f"scenario {ref}: {text}") from None
    return spec.model_copy(update={"scenario": scenario, "scenario_ref": ref})


def _looks_like_path(ref: str) -> bool:
    return ref.lower().endswith((".yaml", ".yml")) or "/" in ref or os.sep in ref


def load_job_spec_file(path: Path) -> JobSpec:
    """Reads ``placeit submit``'s SPEC.yaml and resolves its scenario.

    A relative scenario path is relative to the spec file (as mesh paths are relative to
    the scenario file).

    Raises:
        InvalidJobSpec: The file or its scenario is invalid.
    """
    path = Path(path)
    spec = parse_job_spec(read_yaml_mapping(path, "job spec"), source=str(path))
    return resolve_job_spec(spec, base_dir=path.parent.absolute())


def stored_job_spec(job: Job) -> JobSpec:
    """The resolved spec a job was submitted with.

    Raises:
        InvalidJobSpec: The stored spec does not validate or is not resolved (it was not
            submitted through :func:`submit_job`).
    """
    spec = parse_job_spec(job.spec, source=f"job {job.id} spec")
    if not spec.is_resolved:
        raise InvalidJobSpec(
            f"job {job.id}: the stored spec does not embed its scenario; submit jobs with "
            "placeit submit / POST /v1/jobs, which embed it"
        )
    return spec


def submit_job(
    queue: JobQueue,
    spec: JobSpec,
    *,
    owner: str | None = None,
    idempotency_key: str | None = None,
) -> Job:
    """Submits a resolved spec; the job is committed when this returns.

    Raises:
        InvalidJobSpec: The spec is not resolved.
        IdempotencyConflict: The key was used for a different spec.
    """
    if not spec.is_resolved:
        raise InvalidJobSpec("resolve the job spec (embed its scenario) before submitting it")
    return queue.submit(
        spec.to_catalogue(),
        owner=owner,
        budget=spec.budget,
        max_attempts=spec.max_attempts,
        idempotency_key=idempotency_key,
    )


def job_status(job: Job) -> dict[str, Any]:
    """What ``placeit status --json`` prints: the contract keys first, then details."""
    d = job.as_dict()
    spec = d.pop("spec")
    scenario = spec.get("scenario")
    d["scenario"] = scenario.get("name") if isinstance(scenario, dict) else scenario
    d["scenario_ref"] = spec.get("scenario_ref")
    d["method"] = spec.get("method")
    d["seed"] = spec.get("seed")
    return d
