"""Observation-only demonstrations from a scripted, physically simulated Baxter.

* `silo.demos.format`: the HDF5 file format (`Demonstration`, `save_demos`, `load_demos`,
  `DemoFileError`, `DEFAULT_SPLITS`); imports no simulator.
* `silo.demos.splits`: deterministic train/test splits (`generate_split`).
* `silo.demos.baxter`: the demonstrators (`record_push_demo`, `record_pick_place_demo`), built
  on `silo.demos.driver` (the Baxter's set-up and pose control) and the task scripts
  `silo.demos.push_script` and `silo.demos.pick_script`.
* `silo.demos.cli`: `silo demos generate|inspect`.
"""

from silo.demos.format import (
    DEFAULT_SPLITS,
    DemoFileError,
    Demonstration,
    load_demos,
    save_demos,
)

__all__ = ["DEFAULT_SPLITS", "DemoFileError", "Demonstration", "load_demos", "save_demos"]
