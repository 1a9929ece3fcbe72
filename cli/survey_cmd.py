"""``muqi survey ...``: the surveyor's deliverables from run folders (sections, volumes,
over/underbreak against a design, change between two surveys)."""

from __future__ import annotations

import click

from cli.survey_compare_cmd import compare_cmd
from cli.survey_overbreak_cmd import overbreak_cmd
from cli.survey_sections_cmd import sections_cmd, volume_cmd


@click.group()
def survey() -> None:
    """Sections, volumes, over/underbreak and change from run folders."""


for _name, _cmd in (
    ("sections", sections_cmd),
    ("volume", volume_cmd),
    ("overbreak", overbreak_cmd),
    ("compare", compare_cmd),
):
    survey.add_command(_cmd, _name)
