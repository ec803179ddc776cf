"""Job specs on the way into the queue, and the data folder's layout.

``placeit submit`` and ``placeit batch`` read specs, resolve their scenario (a built-in
name or a YAML path becomes the full :class:`ScenarioSpec`, embedded in the stored
spec) and submit them; workers turn a stored spec back into a
:class:`~placeit.workers.local.JobRequest`.

The data folder (``PLACEIT_DATA_DIR``, default ``./placeit-data``)::

    catalog.sqlite                     the embedded catalogue (when no database URL)
    datasets/<dataset_id>/             published datasets (catalogued, complete)
    datasets/.partial-<job>-<attempt>-<dataset_id>/   being written (never catalogued)
    jobs/<job_id>/checkpoint.pkl       the search checkpoint of a running job (head file)
    jobs/<job_id>/checkpoint.pkl.log/  its log: one segment of new rows per checkpoint
    meshes/<sha256>.<ext>              uploaded meshes (``mesh_id`` references)
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from pydantic import ValidationError

from placeit.catalog import Job, JobQueue, default_url
from placeit.schemas.jobs import JobSpec
from placeit.schemas.scenario import ScenarioSpec

if TYPE_CHECKING:  # the engine is imported only where a job runs (fast CLI commands)
    from placeit.workers.local import JobRequest

DATA_DIR_ENV = "PLACEIT_DATA_DIR"
DATABASE_URL_ENV = "PLACEIT_DATABASE_URL"
DEFAULT_DATA_DIR = Path("placeit-data")
PARTIAL_PREFIX = ".partial-"

ScenarioLoader = Callable[[str], ScenarioSpec]


class InvalidJobSpec(ValueError):  # noqa: N818 - reads better than InvalidJobSpecError
    """A job spec that cannot run, with a message that says how to fix it."""


def data_dir_from_env(value: str | Path | None = None) -> Path:
    """The data folder: ``value``, else ``PLACEIT_DATA_DIR``, else ``./placeit-data``."""
    if value is not None:
        return Path(value)
    env = os.environ.get(DATA_DIR_ENV)
    return Path(env) if env else DEFAULT_DATA_DIR


def database_url_from_env(data_dir: Path, value: str | None = None) -> str:
    """The catalogue URL: ``value``, else ``PLACEIT_DATABASE_URL``, else SQLite in ``data_dir``."""
    if value:
        return value
    return os.environ.get(DATABASE_URL_ENV) or default_url(data_dir)


@dataclass(frozen=True)
class DataLayout:
    """Where a worker keeps datasets, checkpoints and meshes (see the module docstring).

    Attributes:
        root: The data folder (made absolute).
    """

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root).expanduser().absolute())

    @property
    def datasets(self) -> Path:
        """Folder of published datasets."""
        return self.root / "datasets"

    @property
    def jobs(self) -> Path:
        """Folder of per-job working files (checkpoints)."""
        return self.root / "jobs"

    @property
    def meshes(self) -> Path:
        """Uploaded-mesh store."""
        return self.root / "meshes"

    def job_dir(self, job_id: str) -> Path:
        """A job's working folder."""
        return self.jobs / job_id

    def checkpoint(self, job_id: str) -> Path:
        """Where a job's search checkpoint lives."""
        return self.job_dir(job_id) / "checkpoint.pkl"

    def dataset_dir(self, dataset_id: str) -> Path:
        """Where a published dataset lives."""
        return self.datasets / dataset_id

    def partial_dir(self, job_id: str, attempt: int, dataset_id: str) -> Path:
        """The hidden folder an attempt writes its dataset into before publishing it."""
        return self.datasets / f"{PARTIAL_PREFIX}{job_id}-{attempt}-{dataset_id}"

    @staticmethod
    def parse_partial(name: str) -> tuple[str, int, str] | None:
        """``(job_id, attempt, dataset_id)`` of a partial folder name, else ``None``."""
        if not name.startswith(PARTIAL_PREFIX):
            return None
        parts = name[len(PARTIAL_PREFIX) :].split("-")
        if len(parts) != 3 or not parts[1].isdigit():
            return None
        return parts[0], int(parts[1]), parts[2]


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
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InvalidJobSpec(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise InvalidJobSpec(f"{path}: a {what} file must be a YAML mapping")
    return data


def format_validation_error(exc: ValidationError, source: str) -> str:
    """One line per problem: ``source: field.path: message``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        lines.append(f"{source}: {loc}: {err['msg']}")
    return "; ".join(lines)


def parse_job_spec(data: Mapping[str, Any], source: str = "job spec") -> JobSpec:
    """Validates a job spec mapping.

    Raises:
        InvalidJobSpec: With every problem, field by field.
    """
    try:
        return JobSpec.model_validate(dict(data))
    except ValidationError as exc:
        raise InvalidJobSpec(format_validation_error(exc, source)) from None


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
        raise InvalidJobSpec(format_validation_error(exc, f"scenario {ref}")) from None
    except (ValueError, OSError) as exc:
        raise InvalidJobSpec(f"scenario {ref}: {exc}") from None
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


def job_request(spec: JobSpec, layout: DataLayout) -> JobRequest:
    """The executor's request for a resolved spec."""
    from placeit.workers.local import JobRequest

    return JobRequest(
        scenario=spec.scenario_spec,
        method=spec.method,
        budget=spec.budget,
        seed=spec.seed,
        search=spec.search,
        dr=spec.dr.enabled,
        mesh_dir=layout.meshes,
    )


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
