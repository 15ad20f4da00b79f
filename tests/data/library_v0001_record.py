"""Record the server's answers on ``library_v0001.sqlite`` (the schema-0001 fixture).

The database was built by the code of schema revision 0001, in this directory::

    rtlib precompute --config library_v0001_nominal.toml --no-progress
    rtlib precompute --config library_v0001_exchange.toml --no-progress

and this script, run with that same code, wrote ``library_v0001_answers.json``::

    python library_v0001_record.py library_v0001.sqlite library_v0001_answers.json

``tests/library_db/test_migration.py`` replays the recorded requests on an upgraded copy.
"""
import json
import shutil
import sys
import tempfile
from pathlib import Path

from fastapi.testclient import TestClient
from server.app import create_app
from server.settings import Settings

src = Path(sys.argv[1]); out = Path(sys.argv[2])
tmp = Path(tempfile.mkdtemp()) / "lib.sqlite"
shutil.copy(src, tmp)
STATES = [[0.0, 0.0], [1.5, -1.5], [0.3, -0.7], [-1.2, 0.9], [2.0, 0.1]]
cases = []
for plan_samples in (None, 7):
    with TestClient(create_app(Settings(db=str(tmp), reload_interval_s=0, plan_samples=plan_samples))) as c:
        for name in ("toy2d-nominal", "toy2d-exchange"):
            d = c.get(f"/libraries/{name}").json()
            methods = ["nearest", "idw"] + (["tangent"] if d["has_sensitivity"] else [])
            for method in methods:
                for k, t, states in ((None, None, STATES if plan_samples is None else STATES[2:3]), (3 if method != "nearest" else None, 0.37, STATES[2:4])):
                        for s in states:
                            body = {"state": s, "method": method, "t": t}
                            if k is not None: body["k"] = k
                            r = c.post(f"/libraries/{name}/query", json=body)
                            assert r.status_code == 200, r.text
                            cases.append({"plan_samples": plan_samples, "route": f"/libraries/{name}/query", "request": body, "response": r.json()})
                if plan_samples is not None: continue
                body = {"states": STATES[:3], "method": method, "t": d["horizon"]}
                r = c.post(f"/libraries/{name}/query/batch", json=body); assert r.status_code == 200
                cases.append({"plan_samples": plan_samples, "route": f"/libraries/{name}/query/batch", "request": body, "response": r.json()})
            if plan_samples is None:
                for tid in (5,) if name == "toy2d-nominal" else (14,):
                    for samples in (None, 9):
                        url = f"/libraries/{name}/trajectories/{tid}" + ("" if samples is None else f"?samples={samples}")
                        r = c.get(url); assert r.status_code == 200, r.text
                        cases.append({"plan_samples": None, "route": url, "request": None, "response": r.json()})
                cases.append({"plan_samples": None, "route": f"/libraries/{name}", "request": None, "response": d})
out.write_text(json.dumps({"cases": cases}, separators=(",", ":"), allow_nan=False))
print(len(cases), "cases")
