"""rtlib server package: the online half of the trajectory library (thesis §6.5).

* :mod:`server.neighbors` — domain-scaled k-nearest-neighbour search (scikit-learn
  KDTree, scipy cKDTree, or brute force; one scikit-learn-style contract);
* :mod:`server.index` — one library in memory and the nearest/idw/tangent blending;
* :mod:`server.options` — index options and library metadata;
* :mod:`server.registry` — all served libraries, rebuilt and swapped atomically (hot reload);
* :mod:`server.schemas`, :mod:`server.app` — the HTTP contract (FastAPI);
* :mod:`server.fastpath`, :mod:`server.encode` — the query route's pure ASGI fast path and its orjson answers;
* :mod:`server.middleware` — Prometheus metrics and the body-size limit;
* :mod:`server.auth` — the API token (required off loopback) and the /ui login cookie;
* :mod:`server.settings` — configuration (``RTLIB_*``; ``rtlib serve`` is in :mod:`clients.cli.serve`).
"""
