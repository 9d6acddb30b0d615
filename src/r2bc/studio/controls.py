"""The session's controls: the page's defaults (r2bc.web.pages) with the person's remapping, kept in the
session folder (``controls.json``) so the next run shows them again."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from r2bc.storage.files import write_json
from r2bc.web.pages import DEFAULT_CONTROLS

log = logging.getLogger("r2bc.studio")


class Controls:
    def __init__(self, folder: Path):
        self.path = Path(folder) / "controls.json"
        self.mapping = dict(DEFAULT_CONTROLS)
        if self.path.exists():
            try:
                self.mapping.update(json.loads(self.path.read_text()))
            except json.JSONDecodeError:
                log.warning("%s is not JSON; using the default controls", self.path)

    def remap(self, mapping: dict) -> dict:
        """Take the page's new mapping (already validated) and save it."""
        self.mapping = {**self.mapping, **mapping}
        write_json(self.path, self.mapping)
        return self.mapping
