"""JSON bytes of query answers, written with orjson straight from the numpy arrays.

The query routes return these bytes in a plain ``Response``: FastAPI then neither
re-validates the answer against ``QueryResponse`` nor runs its generic encoder; the
route still declares ``response_model`` so the OpenAPI schema is unchanged. The bytes
are the same document as ``json.dumps(result.to_dict())`` (numbers to the last digit).
"""

from __future__ import annotations

import numpy as np
import orjson

from server.index import QueryResult

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def _c(a: np.ndarray) -> np.ndarray:
    # orjson serialises C-contiguous native arrays only
    return a if a.flags.c_contiguous else np.ascontiguousarray(a)


def _doc(r: QueryResult) -> dict:
    return {
        "u": _c(r.u),
        "plan": {"t": _c(r.plan_t), "u": _c(r.plan_u), "x": _c(r.plan_x)},
        "neighbors": [{"id": i, "distance": d, "weight": w} for i, d, w in zip(r.ids.tolist(), r.distance.tolist(), r.weight.tolist())],
        "in_domain": r.in_domain,
    }


def query_json(result: QueryResult) -> bytes:
    """``QueryResponse`` document of one answer."""
    return orjson.dumps(_doc(result), option=_OPTIONS)


def batch_json(results: list[QueryResult]) -> bytes:
    """``BatchQueryResponse`` document of several answers."""
    return orjson.dumps({"results": [_doc(r) for r in results]}, option=_OPTIONS)
