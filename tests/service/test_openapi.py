"""The checked-in openapi.yaml is what the app serves, and the live server honours it.

The property test drives a live embedded server with schemathesis (bounded
examples per operation) and asserts that no request gets a 5xx answer.
"""

from __future__ import annotations

import pytest
import schemathesis
import yaml
from hypothesis import HealthCheck, given, settings

from service.openapi import ROOT, render
from tests.service.conftest import LiveServer, make_settings


def test_openapi_yaml_is_up_to_date():
    checked_in = (ROOT / "openapi.yaml").read_text()
    assert checked_in == render(), "openapi.yaml drifted: run python -m service.openapi"


def test_operation_ids_are_tag_name_and_routes_documented():
    doc = yaml.safe_load((ROOT / "openapi.yaml").read_text())
    ops = {op["operationId"] for path in doc["paths"].values() for op in path.values()}
    assert {"jobs-create_job", "jobs-get_job", "jobs-list_jobs", "jobs-get_artifact"} <= ops
    assert {"jobs-cancel_job", "jobs-delete_job", "health-readyz", "health-metrics"} <= ops
    create = doc["paths"]["/v1/jobs"]["post"]["responses"]
    assert {"202", "413", "415", "422", "429"} <= set(create)


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    data = tmp_path_factory.mktemp("schemathesis")
    server = LiveServer(make_settings("embedded", data, None, workers=1, inspect_timeout_s=2))
    server.start()
    yield server
    server.stop()


SCHEMA = schemathesis.openapi.from_path(ROOT / "openapi.yaml")
OPERATIONS = {r.ok().label: r.ok() for r in SCHEMA.get_all_operations()}


@pytest.mark.parametrize("label", sorted(OPERATIONS))
def test_no_server_errors(label, live):
    # schemathesis generates valid and invalid requests from the document
    documented_503 = label in ("POST /v1/generate", "GET /readyz")

    @settings(
        max_examples=12,
        deadline=None,
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    @given(case=OPERATIONS[label].as_strategy())
    def check(case):
        response = case.call(base_url=live.url, timeout=60)
        assert response.status_code < 500 or (documented_503 and response.status_code == 503), (
            label,
            response.status_code,
            response.text[:300],
        )

    check()
