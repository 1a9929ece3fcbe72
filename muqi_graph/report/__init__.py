"""Reports of a run: the HTML report, its figures, and the run folder."""
