"""The surveyor's deliverables from a run folder: centreline and sections, over/underbreak
against a design, void volumes, change between two surveys."""
