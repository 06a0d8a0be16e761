"""Import robosuite without its start-up chatter; import this module before robosuite.

robosuite 1.5.2 logs five warnings on import (no private macro file, three lines on how to make
one, no `robosuite_models`, no mink IK for the GR1 robot: none of them concern the Sawyer and
Baxter scenes used here) and an INFO line every time an env loads a controller config. This
module drops exactly those import notices with a filter on robosuite's logger, imports
robosuite, and raises that logger to WARNING, so any other warning or error robosuite logs is
still shown. Importing it twice is harmless.
"""

from __future__ import annotations

import logging

ROBOSUITE_LOGGER = "robosuite_logs"
"""The logger robosuite writes to (`robosuite.utils.log_utils.DefaultLogger`)."""

IMPORT_NOTICES = (
    "No private macro file found",
    "It is recommended to use a private macro file",
    "To setup, run:",
    "Could not import robosuite_models",
    "Could not load the mink-based whole-body IK",
)
"""Starts of the messages robosuite logs while it is imported; records starting so are dropped."""


class DropImportNotices(logging.Filter):
    """Drops robosuite's import-time notices (`IMPORT_NOTICES`); passes every other record."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not record.getMessage().startswith(IMPORT_NOTICES)


def quiet_robosuite() -> None:
    """Install the filter (once), import robosuite, and set its logger to WARNING."""
    logger = logging.getLogger(ROBOSUITE_LOGGER)
    if not any(isinstance(f, DropImportNotices) for f in logger.filters):
        logger.addFilter(DropImportNotices())
    import robosuite  # noqa: F401  (its import logs the notices; the filter is in place)

    logger.setLevel(logging.WARNING)


quiet_robosuite()
