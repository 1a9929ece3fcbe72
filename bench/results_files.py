"""Reading bench/results/*.json back: the figures and where they came from.

Most files are written by ``common.write_results`` ({"bench", "date", "revision", "machine",
"figures"}); a few older ones (``pf_mit_csail.json``) hold the figures at the top level with no
machine or revision. :func:`load` hides the difference.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

NOT_MEASURED = "not measured"
NOT_IN_RESULTS = "not in results"


@dataclass(frozen=True)
class Results:
    """One results file: ``figures`` and its provenance (empty strings where not recorded)."""

    path: Path
    figures: dict[str, Any]
    date: str
    revision: str
    host: str
    cpu: str
    cores: int | None

    @property
    def source(self) -> str:
        """``file @ revision (host, date)``, saying what was not recorded."""
        rev = self.revision or "revision not recorded"
        where = ", ".join(x for x in (self.host, self.date) if x) or "machine not recorded"
        return f"`{self.path.name}` @ {rev} ({where})"


def load(path: Path) -> Results | None:
    """The results file at ``path``, or None when it is missing or not a JSON object."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    wrapped = isinstance(data.get("figures"), dict)
    figures = data["figures"] if wrapped else data
    m = data.get("machine") if isinstance(data.get("machine"), dict) else {}
    return Results(
        Path(path),
        figures,
        str(data.get("date", "")),
        str(data.get("revision", "")),
        str(m.get("host", "")),
        str(m.get("cpu", "")),
        m.get("cores"),
    )


def dig(obj: Any, *keys: Any) -> Any:
    """``obj[k0][k1]...``, or None where a key or index is missing."""
    for k in keys:
        try:
            obj = obj[k]
        except (KeyError, IndexError, TypeError):
            return None
    return obj
