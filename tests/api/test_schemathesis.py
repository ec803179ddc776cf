"""Property-based tests over the OpenAPI schema (schemathesis, in-process over ASGI).

Every operation is called with generated valid and invalid inputs and a valid API key;
no response may be a 5xx, and every response must match the documented status codes,
content types, headers and schemas. The catalogue holds a mesh, a scenario, a job and
a dataset so that not everything is a 404. Examples are bounded to stay well under
two minutes.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import positive_data_acceptance

from placeit.api.main import create_app
from tests.api.api_testing import Harness, cube_stl, make_settings, running_app

MAX_EXAMPLES = 40

# Schema-valid is not always acceptable here: a schema cannot say "a parsable, solid
# mesh file" or "a built-in mesh name" (the engine's list), so such requests get a
# documented 4xx. Every other check runs: no 5xx, status codes, content types, headers
# and bodies as documented, and invalid data rejected.
EXCLUDED_CHECKS = [positive_data_acceptance]


@pytest.fixture(scope="module")
def harness(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Harness]:
    settings_ = make_settings(tmp_path_factory.mktemp("fuzz"), sse_max_seconds=0.5)
    with running_app(settings_) as h:
        mesh = h.upload("cube.stl", cube_stl())
        assert mesh.status_code == 201
        made = h.client.post(
            "/v1/scenarios",
            headers=h.auth(),
            json={
                "name": "cube",
                "object": {"mesh_id": mesh.json()["id"], "mass": 0.2},
                "support": {"builtin": "table"},
            },
        )
        assert made.status_code == 201
        h.register_dataset("alice", placements=10, evaluations=30)
        job = h.client.post(
            "/v1/jobs",
            headers=h.auth(),
            json={"scenario_id": made.json()["id"], "method": "rand_sample", "budget": 50},
        )
        assert job.status_code == 202
        yield h


@pytest.fixture(scope="module")
def api_schema(harness: Harness) -> Iterator[Any]:
    # A second app on the same catalogue; schemathesis runs its lifespan.
    app = create_app(harness.ctx.settings)
    yield schemathesis.openapi.from_asgi("/openapi.json", app)
    app.state.placeit.close()


def _run_operation(operation: Any, mode: GenerationMode, headers: dict[str, str]) -> None:
    # The key is a fixed header of the strategy, so negative cases never "drop" it only
    # to have it added back at call time; it is also passed explicitly at call time,
    # so schemathesis knows it is valid and probes that a missing or invalid key is 401.
    @given(case=operation.as_strategy(generation_mode=mode, headers=headers))
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        database=None,
        derandomize=True,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    def run(case: Any) -> None:
        case.call_and_validate(headers=headers, excluded_checks=EXCLUDED_CHECKS)

    run()


# schemathesis.pytest.from_fixture does not work with pytest 9 (it sets Node._nodeid),
# so the operations are driven through their Hypothesis strategies directly.
@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_api_conforms_to_its_schema(
    api_schema: Any, harness: Harness, mode: GenerationMode
) -> None:
    failures: list[str] = []
    operations = 0
    for result in api_schema.get_all_operations():
        operation = result.ok()
        operations += 1
        try:
            _run_operation(operation, mode, harness.auth())
        except Unsatisfiable:
            assert mode == GenerationMode.NEGATIVE  # no parameters: nothing to make invalid
        except Exception as exc:  # collect every operation's failure, then report them all
            failures.append(f"{operation.method.upper()} {operation.path}: {exc}")
    assert operations >= 15
    assert not failures, "\n\n".join(failures)
