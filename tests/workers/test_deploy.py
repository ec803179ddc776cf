"""deploy/: the manifests parse, and every placeit command they run exists with its options."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path
from typing import Any

import pytest
import typer
import yaml

from placeit.cli import app
from placeit.workers.batch import load_experiment
from placeit.workers.jobs import load_job_spec_file

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
PENDING = {"serve": "the REST API (`placeit serve`) comes with the API issue"}
"""Commands the deploy files reference before they exist."""


def _commands() -> dict[str, Any]:
    group = typer.main.get_command(app)
    return dict(group.commands)  # type: ignore[attr-defined]


def check_placeit_args(args: list[str]) -> None:
    """``args`` (without the leading ``placeit``) name a command and its options."""
    commands = _commands()
    name = args[0]
    if name not in commands:
        assert name in PENDING, f"placeit {name}: no such command"
        return
    command = commands[name]
    if hasattr(command, "commands"):  # a sub-group, e.g. `placeit scenarios list`
        command = command.commands[args[1]]
        args = args[1:]
    declared = {opt for p in command.params for opt in getattr(p, "opts", [])}
    declared |= {opt for p in command.params for opt in getattr(p, "secondary_opts", [])}
    for token in args[1:]:
        if token.startswith("--"):
            assert token.split("=")[0] in declared, f"placeit {name}: no option {token}"


def _load_all(name: str) -> list[Any]:
    return list(yaml.safe_load_all((DEPLOY / name).read_text()))


@pytest.mark.parametrize(
    "name",
    ["compose.yaml", "ray-cluster.yaml", "kuberay-raycluster.yaml", "kuberay-rayjob.yaml"],
)
def test_the_yaml_files_parse(name: str) -> None:
    docs = _load_all(name)
    assert docs and all(isinstance(d, dict) for d in docs)


def test_the_dockerfile_installs_the_project_as_a_non_root_user() -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim\b", text, re.M)
    assert '".[all]"' in text
    users = re.findall(r"^USER (\S+)", text, re.M)
    assert users and users[-1] not in ("root", "0")
    entrypoint = json.loads(re.search(r"^ENTRYPOINT (.+)$", text, re.M).group(1))  # type: ignore[union-attr]
    cmd = json.loads(re.search(r"^CMD (.+)$", text, re.M).group(1))  # type: ignore[union-attr]
    assert entrypoint == ["placeit"]
    check_placeit_args(cmd)


def test_compose_services_run_existing_commands() -> None:
    (compose,) = _load_all("compose.yaml")
    services = compose["services"]
    assert {"postgres", "ray-head", "ray-worker", "api", "worker"} <= set(services)
    for name, service in services.items():
        if service.get("image", "").startswith("postgres"):
            continue
        command = service["command"]
        if service.get("entrypoint") == ["ray"]:
            assert command[0] == "start", name
            continue
        assert service.get("entrypoint") is None  # the image's ENTRYPOINT: placeit
        check_placeit_args(command)
    env = services["worker"]["environment"]
    assert env["PLACEIT_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert env["RAY_ADDRESS"] == "ray-head:6379"


def test_kuberay_manifests_run_existing_commands() -> None:
    job = next(d for d in _load_all("kuberay-rayjob.yaml") if d["kind"] == "RayJob")
    assert job["apiVersion"] == "ray.io/v1"
    entrypoint = shlex.split(job["spec"]["entrypoint"])
    assert entrypoint[:3] == ["placeit", "batch", "/config/exp.yaml"]
    check_placeit_args(entrypoint[1:])
    config = next(d for d in _load_all("kuberay-rayjob.yaml") if d["kind"] == "ConfigMap")
    assert "exp.yaml" in config["data"]
    docs = {d["kind"]: d for d in _load_all("kuberay-raycluster.yaml")}
    assert docs["RayCluster"]["apiVersion"] == "ray.io/v1"
    container = docs["Deployment"]["spec"]["template"]["spec"]["containers"][0]
    check_placeit_args(container["args"])


def test_ray_up_config_installs_placeit() -> None:
    (config,) = _load_all("ray-cluster.yaml")
    assert config["provider"]["type"] == "local"
    setup = " ".join(config["setup_commands"])
    assert "placeit[all]" in setup
    assert any("ray start --head" in c for c in config["head_start_ray_commands"])
    assert any("--address=$RAY_HEAD_IP:6379" in c for c in config["worker_start_ray_commands"])


def test_the_example_specs_validate(tmp_path: Path) -> None:
    spec = load_job_spec_file(DEPLOY / "config" / "job.yaml")
    assert spec.is_resolved and spec.budget == 20000
    experiment = load_experiment(DEPLOY / "config" / "exp.yaml")
    assert experiment.size == 8
    (_, rayjob) = _load_all("kuberay-rayjob.yaml")
    assert rayjob["kind"] == "RayJob"
    embedded = tmp_path / "exp.yaml"
    (configmap,) = [d for d in _load_all("kuberay-rayjob.yaml") if d["kind"] == "ConfigMap"]
    embedded.write_text(configmap["data"]["exp.yaml"])
    assert load_experiment(embedded).size == 8


def test_unknown_commands_and_options_are_caught() -> None:
    with pytest.raises(AssertionError, match="no such command"):
        check_placeit_args(["frobnicate"])
    with pytest.raises(AssertionError, match="no option"):
        check_placeit_args(["worker", "--turbo"])
