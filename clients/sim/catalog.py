"""The scenario catalog: scenarios loaded from data files, one file per scenario.

Every ``*.json`` file of a directory (by default ``clients/sim/scenarios/``) is a
:class:`~clients.sim.scenario.ScenarioFile` named after its scenario and holding every
version of it. A new scenario is a new file; a changed number is a new version in the
scenario's file, so stored results keep naming the numbers they were made with.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Iterable

from pydantic import ValidationError

from clients.sim.scenario import Scenario, ScenarioFile

#: The directory of the scenarios that ship with rtlib.
SCENARIO_DIR = Path(__file__).with_name("scenarios")


class Catalog:
    """Scenarios by name and version; built once, then read only.

    Parameters
    ----------
    scenarios:
        The scenarios; a ``name@vN`` given twice must be the same scenario both times.
    """

    def __init__(self, scenarios: Iterable[Scenario] = ()):
        self._versions: dict[str, dict[int, Scenario]] = {}
        for sc in scenarios:
            versions = self._versions.setdefault(sc.name, {})
            if sc.version in versions and versions[sc.version] != sc:
                raise ValueError(f"version: {sc.key} is given twice with different numbers; bump the version")
            versions[sc.version] = sc

    @classmethod
    def from_dir(cls, directory: Path | str = SCENARIO_DIR) -> "Catalog":
        """Every scenario file of ``directory``; a bad file raises naming the file and the field."""
        directory = Path(directory)
        files = sorted(directory.glob("*.json"))
        if not files:
            raise ValueError(f"directory: no scenario files (*.json) in {directory}")
        scenarios: list[Scenario] = []
        for path in files:
            try:
                data = ScenarioFile.model_validate_json(path.read_text())
            except ValidationError as exc:
                err = exc.errors()[0]
                raise ValueError(f"{path.name}: {'.'.join(map(str, err['loc']))}: {err['msg']}") from None
            if data.name != path.stem:
                raise ValueError(f"name: {path.name} holds scenario {data.name!r}; name the file {data.name}.json")
            scenarios += data.versions
        return cls(scenarios)

    def names(self) -> list[str]:
        return sorted(self._versions)

    def versions(self, name: str) -> dict[int, Scenario]:
        """Every version of scenario ``name``, by version number."""
        self._known(name)
        return dict(self._versions[name])

    def __iter__(self):
        for name in self.names():
            yield from (self._versions[name][v] for v in sorted(self._versions[name]))

    def get(self, name: str) -> Scenario:
        """``name`` (latest version) or ``name@vN``; unknown names list the known ones."""
        base, _, ver = name.partition("@")
        self._known(base)
        versions = self._versions[base]
        if not ver:
            return versions[max(versions)]
        try:
            v = int(ver.lstrip("v"))
        except ValueError:
            raise ValueError(f"scenario: bad version {ver!r} in {name!r}; use name@vN") from None
        if v not in versions:
            raise ValueError(f"scenario: {base} has no version {v}; known: {', '.join(f'v{k}' for k in sorted(versions))}")
        return versions[v]

    def _known(self, name: str) -> None:
        if name not in self._versions:
            raise ValueError(f"scenario: unknown scenario {name!r}; known: {', '.join(self.names())}")


@lru_cache(maxsize=1)
def default_catalog() -> Catalog:
    """The scenarios shipped in :data:`SCENARIO_DIR` (read once per process)."""
    return Catalog.from_dir(SCENARIO_DIR)


def get_scenario(name: str) -> Scenario:
    """A scenario of the default catalog: ``name`` (latest version) or ``name@vN``."""
    return default_catalog().get(name)


def scenario_names() -> list[str]:
    return default_catalog().names()
