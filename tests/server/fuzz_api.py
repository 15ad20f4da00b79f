"""Schema-driven fuzzing of the HTTP API with schemathesis (shared by test_fuzz.py and
benchmarks/bench_fuzz.py; unique module name: test dirs have no __init__).

Cases come from the app's own OpenAPI schema, in both of schemathesis's modes
(``positive``: requests the schema allows, ``negative``: requests it forbids). The schema
cannot say which library names exist or how long a state is, so a share of the cases is
made *library-aware*: the path's ``name`` and ``id`` become stored ones and a query body's
``state(s)`` the right length (finite floats from the domain out to the largest double).
Every response must be non-5xx and conform to the schema (status code, content type,
headers, body); unmodified negative cases must also be rejected with a 4xx.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

CONFORMANCE = [not_a_server_error, status_code_conformance, content_type_conformance, response_headers_conformance, response_schema_conformance]


@dataclass
class Library:
    """What the fuzzer may know of a stored library: its name, state size and trajectory ids."""

    name: str
    state_dim: int
    ids: list[int]


@dataclass
class FuzzReport:
    requests: int = 0
    statuses: Counter = field(default_factory=Counter)  # (operation, mode, status) -> count
    failures: list[str] = field(default_factory=list)  # one line per failed check or 5xx, with a curl reproducer
    seconds: float = 0.0

    @property
    def server_errors(self) -> int:
        return sum(v for (_, _, status), v in self.statuses.items() if status == "EXC" or int(status) >= 500)


def _numbers():
    return st.one_of(st.floats(-3, 3), st.floats(allow_nan=False, allow_infinity=False), st.integers(-(10**6), 10**6))


def fuzz(schema, libraries: list[Library], *, examples: int, call_kwargs: dict | None = None, deadline_s: float = 600.0, derandomize: bool = True) -> FuzzReport:
    """Run ``examples`` cases per operation and mode (fewer when the schema allows fewer);
    stop starting new operations after ``deadline_s`` seconds."""
    report = FuzzReport()
    call_kwargs = call_kwargs or {}
    start = time.monotonic()
    for result in schema.get_all_operations():
        op = result.ok()
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE):
            if time.monotonic() - start > deadline_s:
                break

            @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), database=None, derandomize=derandomize)
            @given(case=op.as_strategy(generation_mode=mode), data=st.data())
            def run(case, data):
                aware = bool(libraries) and data.draw(st.integers(0, 3)) > 0  # three in four cases
                if aware and case.path_parameters and "name" in case.path_parameters:
                    lib = data.draw(st.sampled_from(libraries))
                    case.path_parameters["name"] = lib.name
                    if "id" in case.path_parameters and lib.ids and data.draw(st.booleans()):
                        case.path_parameters["id"] = data.draw(st.sampled_from(lib.ids))
                    if isinstance(case.body, dict):
                        vec = st.lists(_numbers(), min_size=lib.state_dim, max_size=lib.state_dim)
                        if "state" in case.body or mode.is_positive:
                            case.body["state" if "batch" not in op.path else "states"] = data.draw(vec if "batch" not in op.path else st.lists(vec, max_size=70))
                        for key in ("k", "t"):
                            if data.draw(st.booleans()):
                                case.body.pop(key, None)
                report.requests += 1
                try:
                    response = case.call(**call_kwargs)
                except Exception as exc:  # in-process: the app raised, which a server answers with 500
                    report.statuses[(op.label, mode.value, "EXC")] += 1
                    report.failures.append(f"{op.label}: {type(exc).__name__}: {exc} | {case.as_curl_command()}")
                    return
                report.statuses[(op.label, mode.value, response.status_code)] += 1
                # a negative case made library-aware may have become valid: only the conformance checks apply
                checks = CONFORMANCE + ([negative_data_rejection] if not mode.is_positive and not aware else [])
                try:
                    case.validate_response(response, checks=checks)
                except BaseException as exc:  # schemathesis raises a FailureGroup (a BaseExceptionGroup)
                    if isinstance(exc, (KeyboardInterrupt, SystemExit)):
                        raise
                    text = str(exc).split("Reproduce with")[0].strip().replace("\n", " ")
                    report.failures.append(f"{op.label} [{response.status_code}]: {text[:400]} | {case.as_curl_command()[:600]}")

            try:
                run()
            except Unsatisfiable:  # e.g. no negative cases exist for an operation without parameters
                pass
    report.seconds = time.monotonic() - start
    return report


def table(report: FuzzReport) -> str:
    lines = [f"{'operation':<44} {'mode':<9} {'status':>6} {'count':>6}"]
    for (label, mode, status), n in sorted(report.statuses.items(), key=lambda kv: (kv[0][0], kv[0][1], str(kv[0][2]))):
        lines.append(f"{label:<44} {mode:<9} {status!s:>6} {n:>6}")
    lines.append(f"{report.requests} requests in {report.seconds:.1f} s; 5xx: {report.server_errors}; failed checks: {len(report.failures)}")
    return "\n".join(lines)
