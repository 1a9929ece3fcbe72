"""Reading a user's YAML file (config, route) with safe loading and one-line errors."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from muqi_graph.errors import MuqiError


def read_yaml(path: Path, what: str, error: type[MuqiError]) -> Any:
    """The parsed content of ``path`` (``yaml.safe_load``: no Python objects); ``what`` names the
    file's role in messages ("config", "route").

    Raises:
        error: the file is missing, unreadable, or not valid YAML (with the line).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{path}: {what} file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{path}: cannot read {what} file: {exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        place = f" at line {mark.line + 1}" if mark is not None else ""
        raise error(f"{path}: not valid YAML{place}") from None
