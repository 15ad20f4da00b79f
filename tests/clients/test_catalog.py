"""The scenario catalog: data files, one per scenario, validated when loaded."""

import json

import pytest
from pydantic import ValidationError

from clients.sim.catalog import SCENARIO_DIR, Catalog, default_catalog
from clients.sim.scenario import ScenarioFile


def _file(name="my-scenario", versions=(1,), **changes) -> dict:
    base = default_catalog().get("toy2d-nodist@v1").model_dump(mode="json")
    return {"name": name, "notes": ["a test scenario"],
            "versions": [{**base, "name": name, "version": v, **changes} for v in versions]}


def test_shipped_files_are_in_the_file_format_and_named_after_their_scenario():
    files = sorted(SCENARIO_DIR.glob("*.json"))
    assert [f.stem for f in files] == default_catalog().names()
    for f in files:
        text = f.read_text()
        data = ScenarioFile.model_validate_json(text)
        assert data.to_json() == text, f"{f.name} is not in the canonical layout (write it with ScenarioFile.to_json)"
        assert [sc.version for sc in data.versions] == sorted(sc.version for sc in data.versions)


def test_a_new_scenario_is_a_new_file(tmp_path):
    (tmp_path / "my-scenario.json").write_text(json.dumps(_file(versions=(1, 2), duration=2.0)))
    cat = Catalog.from_dir(tmp_path)
    assert cat.names() == ["my-scenario"]
    assert cat.get("my-scenario").version == 2 and cat.get("my-scenario@v1").duration == 2.0
    assert sorted(cat.versions("my-scenario")) == [1, 2]


def test_bad_files_are_refused_naming_the_file_and_the_field(tmp_path):
    with pytest.raises(ValueError, match="no scenario files"):
        Catalog.from_dir(tmp_path)
    (tmp_path / "other-name.json").write_text(json.dumps(_file()))
    with pytest.raises(ValueError, match="name: other-name.json holds scenario 'my-scenario'"):
        Catalog.from_dir(tmp_path)
    (tmp_path / "other-name.json").unlink()
    (tmp_path / "my-scenario.json").write_text(json.dumps(_file(duration=-1.0)))
    with pytest.raises(ValueError, match="my-scenario.json: versions.0.duration: Input should be greater than 0"):
        Catalog.from_dir(tmp_path)
    with pytest.raises(ValidationError, match="version number appears twice"):
        ScenarioFile.model_validate(_file(versions=(1, 1)))
    with pytest.raises(ValidationError, match="is named 'my-scenario', not 'x'"):
        ScenarioFile.model_validate({**_file(), "name": "x"})


def test_a_key_given_twice_must_hold_the_same_numbers():
    sc = default_catalog().get("toy2d-nodist@v1")
    assert Catalog([sc, sc]).get("toy2d-nodist") == sc
    with pytest.raises(ValueError, match="toy2d-nodist@v1 is given twice with different numbers"):
        Catalog([sc, sc.with_(duration=1.0)])
